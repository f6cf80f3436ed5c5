"""Neural core timings per preset on CPU, and Loopy vs Open3D's frame-to-model SLAM on the same sequence.

Run: .venv/bin/python bench/bench_core.py [--bag bags/synthetic_room_loop] [--frames 300] [--skip-full]
Prints ms per tracking and mapping iteration and the implied s/frame for each preset, then runs
loopy-offline (cpu preset) and open3d.t.pipelines.slam.Model on the same frames and prints ATE and s/frame.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import torch

from loopy_mapper.decoders import decoders_for
from loopy_mapper.frame import prepare_frame
from loopy_mapper.mapping import Mapper
from loopy_msgs_py.bags.bag_io import read_bag_frames, read_ground_truth
from loopy_msgs_py.evaluation.trajectory_metrics import evaluate_trajectory
from loopy_msgs_py.slam_config import load_preset
from loopy_tracker.offline import run_offline
from loopy_tracker.tracking import FrameTracker


def per_iteration(frames, preset: str, n_iters: int = 10) -> tuple[float, float, float]:
    cfg = load_preset(preset)
    dec = decoders_for(cfg)
    m = Mapper(cfg, dec)
    f0 = prepare_frame(frames[0].rgb, frames[0].depth, frames[0].intrinsics, cfg.points)
    m.map(f0, np.eye(4), 0, iters=1, is_keyframe=True)
    t = time.perf_counter()
    m.optimize([m.keyframes[0]], n_iters)
    map_ms = (time.perf_counter() - t) * 1e3 / n_iters
    f1 = prepare_frame(frames[1].rgb, frames[1].depth, frames[1].intrinsics, cfg.points)
    t = time.perf_counter()
    FrameTracker(cfg).track(m.cloud, dec, f1, np.eye(4), iters=n_iters)
    track_ms = (time.perf_counter() - t) * 1e3 / n_iters
    s_frame = (cfg.tracking.iters * track_ms + cfg.mapping.iters * map_ms / cfg.mapping.every) / 1e3
    return track_ms, map_ms, s_frame


def open3d_model(frames, voxel: float = 0.02, depth_max: float = 5.0) -> tuple[np.ndarray, float]:
    dev = o3d.core.Device('CPU:0')
    intr = frames[0].intrinsics
    K = o3d.core.Tensor(intr.K, o3d.core.Dtype.Float64)
    T = o3d.core.Tensor(np.eye(4), o3d.core.Dtype.Float64)
    model = o3d.t.pipelines.slam.Model(voxel, 16, 20000, T, dev)
    inp = o3d.t.pipelines.slam.Frame(intr.height, intr.width, K, dev)
    ray = o3d.t.pipelines.slam.Frame(intr.height, intr.width, K, dev)
    poses = []
    t0 = time.perf_counter()
    for i, f in enumerate(frames):
        inp.set_data_from_image('depth', o3d.t.geometry.Image(np.rint(f.depth * 1000).astype(np.uint16)))
        inp.set_data_from_image('color', o3d.t.geometry.Image(np.ascontiguousarray(f.rgb)))
        if i > 0:
            res = model.track_frame_to_model(inp, ray, 1000.0, depth_max, 0.07)
            T = T @ res.transformation
        model.update_frame_pose(i, T)
        model.integrate(inp, 1000.0, depth_max)
        model.synthesize_model_frame(ray, 1000.0, 0.1, depth_max)
        poses.append(T.numpy().copy())
    return np.array(poses), (time.perf_counter() - t0) / len(frames)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument('--bag', default='bags/synthetic_room_loop')
    ap.add_argument('--frames', type=int, default=300)
    ap.add_argument('--skip-full', action='store_true', help='only the per-iteration timings')
    a = ap.parse_args()
    torch.set_num_threads(2)
    frames, _ = read_bag_frames(a.bag)
    frames = frames[:a.frames]
    print(f'{"preset":10s} {"track ms/iter":>14s} {"map ms/iter":>12s} {"implied s/frame":>16s}')
    for preset in ('cpu', 'replica', 'tum', 'scannet'):
        tr, mp, sf = per_iteration(frames, preset)
        print(f'{preset:10s} {tr:14.1f} {mp:12.1f} {sf:16.2f}')
    if a.skip_full:
        return
    gt_s, gt_p = read_ground_truth(a.bag)
    stamps = [f.stamp for f in frames]
    o3d_poses, o3d_sf = open3d_model(frames)
    o3d_ate = evaluate_trajectory(stamps, o3d_poses, gt_s, gt_p).ate_rmse_m
    with tempfile.TemporaryDirectory() as tmp:
        m = run_offline(a.bag, Path(tmp), 'cpu', max_frames=a.frames, render_every=0, finalize=False,
                        log=lambda s: None)
        from loopy_msgs_py.evaluation.trajectory_metrics import read_tum_trajectory
        est_s, est_p = read_tum_trajectory(Path(tmp) / 'trajectory.txt')
    ours_ate = evaluate_trajectory(est_s, est_p, gt_s, gt_p).ate_rmse_m
    print(f'\n{len(frames)} frames of {a.bag}')
    print(f'{"method":42s} {"ATE RMSE (cm)":>14s} {"s/frame":>8s}')
    print(f'{"loopy-offline --preset cpu (neural points)":42s} {ours_ate * 100:14.2f} {1 / m["capture_fps"]:8.2f}')
    print(f'{"open3d.t.pipelines.slam.Model (TSDF, 2 cm)":42s} {o3d_ate * 100:14.2f} {o3d_sf:8.3f}')


if __name__ == '__main__':
    main()
