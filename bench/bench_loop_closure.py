"""Loop-closure timings on CPU: TSDF integration, surface extraction, BoW, registration, PGO.

Run: .venv/bin/python bench/bench_loop_closure.py [--bag bags/synthetic_room_loop] [--submap-frames 10]
     [--icp-voxel 0.02]
Builds submap surfaces from the bag's frames with their ground-truth poses (timing only: the SLAM never does
this), computes each submap's registration features once (as the loop closer does), registers each submap with
the one before and the last with the first (the loop), and runs the pose graph over all of them. Prints
seconds per operation, and each registration's error against the truth (the surfaces share the world frame,
so the true transformation is the identity).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from loopy_loop_closer.place_recognition import PlaceRecognizer
from loopy_loop_closer.pose_graph import SubmapPoseGraph
from loopy_loop_closer.registration import Surface, register
from loopy_loop_closer.submap_surface import SubmapSurface
from loopy_loop_closer.vocabulary import Vocabulary
from loopy_msgs_py.bags.bag_io import read_bag_frames, read_ground_truth
from loopy_msgs_py.slam_config import RegistrationConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--bag', default='bags/synthetic_room_loop')
    ap.add_argument('--submap-frames', type=int, default=10)
    ap.add_argument('--ransac-iterations', type=int, default=50000)
    ap.add_argument('--ransac-confidence', type=float, default=0.95)
    ap.add_argument('--icp-voxel', type=float, default=0.0,
                    help='m: icp_voxel_m (0: ICP on every surface vertex only, as the paper; 0.02, the cpu preset: '
                         'a coarse stage first, deviation 36)')
    a = ap.parse_args()
    frames, _ = read_bag_frames(a.bag)
    frames = list(frames)
    _, gt = read_ground_truth(a.bag)
    n = len(frames) // a.submap_frames
    t_int, t_ext, clouds = [], [], []
    places = PlaceRecognizer(Vocabulary.load())
    t_bow = []
    for s in range(n):
        surf = SubmapSurface()
        for f, T in zip(frames[s * a.submap_frames:(s + 1) * a.submap_frames], gt[s * a.submap_frames:]):
            t0 = time.monotonic()
            surf.integrate(f.depth, f.intrinsics, T)
            t_int.append(time.monotonic() - t0)
        t0 = time.monotonic()
        clouds.append(surf.point_cloud())
        t_ext.append(time.monotonic() - t0)
        t0 = time.monotonic()
        places.add_keyframe(s, frames[s * a.submap_frames].rgb)
        places.query(s)
        t_bow.append(time.monotonic() - t0)
    cfg = RegistrationConfig(ransac_iterations=a.ransac_iterations, ransac_confidence=a.ransac_confidence,
                             icp_voxel=a.icp_voxel)
    t0 = time.monotonic()
    surfaces = [Surface.of(c, cfg.voxel, cfg.icp_voxel) for c in clouds]
    t_feat = (time.monotonic() - t0) / n
    graph = SubmapPoseGraph()
    t_reg, fits, errs = [], [], []
    pairs = [(s, s - 1) for s in range(1, n)] + [(n - 1, 0)]
    for s, t in pairs:
        t0 = time.monotonic()
        c = register(surfaces[s], surfaces[t], s, t, cfg)
        t_reg.append(time.monotonic() - t0)
        if c is None:
            continue
        fits.append(c.fitness)
        errs.append(np.linalg.norm(c.transformation[:3, 3]))
        (graph.add_odometry if s == t + 1 else graph.add_loop)(c)
    t_pgo = []
    for _ in range(5):
        t0 = time.monotonic()
        graph.optimize()
        t_pgo.append(time.monotonic() - t0)
    pts = np.mean([len(c.points) for c in clouds])
    print(f'{n} submaps of {a.submap_frames} frames, {pts:.0f} surface points each (5/512 m voxels)')
    print(f'TSDF integrate: {1e3 * np.mean(t_int):.1f} ms/frame; surface extraction {np.mean(t_ext):.3f} s/submap')
    print(f'BoW keyframe add + query: {1e3 * np.mean(t_bow):.1f} ms')
    print(f'features (normals, FPFH) once per submap: {t_feat:.3f} s')
    print(f'registration (RANSAC {a.ransac_iterations}/{a.ransac_confidence} + ICP, coarse stage {a.icp_voxel} m): '
          f'{np.mean(t_reg):.2f} s mean, {np.max(t_reg):.2f} s max over {len(t_reg)} pairs '
          f'(mean fitness {np.mean(fits):.2f}); translation error median {1e3 * np.median(errs):.1f} mm, '
          f'mean {1e3 * np.mean(errs):.1f} mm')
    print(f'PGO ({len(graph.nodes())} nodes, {len(graph.loops)} loop edges): {1e3 * np.mean(t_pgo):.1f} ms')


if __name__ == '__main__':
    main()
