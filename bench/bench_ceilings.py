"""What the map's scores could reach on a sequence: the render PSNR of a perfect view-consistent map, and the
mesh F1 of the input depth fused at the true poses against the same fusion at an estimated trajectory.

Run: .venv/bin/python bench/bench_ceilings.py [SOURCE] [--every 20] [--neighbours 1 4 10 20]
     [--trajectory RUN/trajectory.txt]
SOURCE is a bag or dataset folder with ground truth (default bags/synthetic_room_loop); the mesh part needs its
gt_mesh.ply.

Render PSNR. Any 3-D map renders one colour per surface point, whatever the view. The input frames need not agree: a
procedural texture point-sampled without anti-aliasing, JPEG chroma subsampling and sensor noise change a
surface point's colour from one frame to the next. Each scored frame is compared with the mean of its n
neighbours on either side, warped into it through its measured depth and the ground-truth poses (occluded
and out-of-view pixels left out). That mean is what a map fitted to those views at best renders, so its PSNR
bounds what renders of any map can score against the input frames (it sees fewer views than a whole run, so
it is a slightly loose bound); a map finer than the frames' pixels could still gain on it.

Mesh F1. Every 10th frame's input depth TSDF-fused (loopy_msgs_py.tsdf, the mesh voxel of the cpu preset) at
the ground-truth poses, and at the poses of ``--trajectory`` (rigidly aligned to the ground truth as the run's
score is), each scored as the run's mesh is (F1 at 1 cm against the GT mesh culled to the cameras' views). The
first is what a perfect trajectory allows with this sensor noise; the gap to the second is what the trajectory's
error costs, whatever the map.

Ground truth is used here only to score: the SLAM never reads it.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d

from loopy_msgs_py.evaluation.cli import load_ground_truth, load_intrinsics
from loopy_msgs_py.evaluation.mesh_metrics import cull_to_views, mesh_metrics
from loopy_msgs_py.evaluation.run_score import CULL_VIEWS, ground_truth_mesh
from loopy_msgs_py.evaluation.trajectory_metrics import evaluate_trajectory, read_tum_trajectory
from loopy_msgs_py.slam_config import load_preset
from loopy_msgs_py.tsdf import TSDFVolume
from loopy_tracker.offline import open_frames


def warp_into(target, source, T_source_target: np.ndarray):
    """The source frame's colour at each target pixel (bilinear) and where it is valid."""
    K = target.intrinsics
    h, w = target.depth.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    z = np.nan_to_num(target.depth)
    x = np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], -1) @ T_source_target[:3, :3].T \
        + T_source_target[:3, 3]
    with np.errstate(divide='ignore', invalid='ignore'):
        us = (K.fx * x[..., 0] / x[..., 2] + K.cx).astype(np.float32)
        vs = (K.fy * x[..., 1] / x[..., 2] + K.cy).astype(np.float32)
    colour = cv2.remap(source.rgb.astype(np.float32), us, vs, cv2.INTER_LINEAR)
    z_source = cv2.remap(np.nan_to_num(source.depth).astype(np.float32), us, vs, cv2.INTER_NEAREST)
    valid = (z > 0) & (us > 1) & (us < w - 2) & (vs > 1) & (vs < h - 2) & \
        (np.abs(z_source - x[..., 2]) < 0.03 * x[..., 2])
    return colour, valid


def ceiling_psnr(frames, poses, k: int, n: int) -> float | None:
    """PSNR of frame k against the mean of those of its 2n neighbours that see each pixel, over the pixels that
    at least two of them see (the same pixels for every n, nearly)."""
    total, count = np.zeros(frames[k].rgb.shape), np.zeros(frames[k].rgb.shape[:2])
    for j in [j for j in range(k - n, k + n + 1) if j != k and 0 <= j < len(frames)]:
        colour, valid = warp_into(frames[k], frames[j], np.linalg.inv(poses[j]) @ poses[k])
        total[valid] += colour[valid]
        count[valid] += 1
    seen = count >= 2
    if seen.sum() < 100:
        return None
    err = ((total[seen] / count[seen, None] - frames[k].rgb[seen].astype(np.float64)) ** 2).mean()
    return float(10 * np.log10(255 ** 2 / err))


def fused_depth_f1(frames, poses, culled_gt, voxel: float) -> dict:
    """F1 at 1 cm (and its parts) of every 10th frame's depth fused at ``poses``, against the culled GT mesh."""
    volume = TSDFVolume(voxel, 4 * voxel, block_count=4000)
    for k in range(0, len(frames), 10):
        volume.integrate(np.nan_to_num(frames[k].depth), frames[k].intrinsics, poses[k])
    m = mesh_metrics(volume.mesh(), culled_gt, threshold=0.01)
    return {k: m[k] for k in ('f1_1cm', 'precision_1cm', 'recall_1cm')}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('source', nargs='?', default='bags/synthetic_room_loop')
    ap.add_argument('--every', type=int, default=20, help='score every Nth frame')
    ap.add_argument('--neighbours', type=int, nargs='*', default=[1, 4, 10, 20])
    ap.add_argument('--trajectory', help="a run's trajectory.txt to fuse the mesh at as well")
    a = ap.parse_args()
    frames = list(open_frames(a.source))
    gt_stamps, gt_poses = load_ground_truth(a.source)
    poses = [gt_poses[int(np.argmin(np.abs(gt_stamps - f.stamp)))] for f in frames]
    print(f'{"neighbours":>10s} {"frames":>6s} {"ceiling PSNR dB":>15s}')
    scored = range(max(a.neighbours), len(frames) - max(a.neighbours), a.every)   # the same frames for every n
    for n in a.neighbours:
        scores = [s for k in scored if (s := ceiling_psnr(frames, poses, k, n)) is not None]
        print(f'{2 * n:10d} {len(scores):6d} {np.mean(scores):15.2f}', flush=True)
    gt_mesh = ground_truth_mesh(Path(a.source))
    if gt_mesh is None:
        return
    culled = cull_to_views(o3d.io.read_triangle_mesh(str(gt_mesh)),
                           gt_poses[np.linspace(0, len(gt_poses) - 1, min(CULL_VIEWS, len(gt_poses))).round().astype(int)],
                           load_intrinsics(a.source))
    voxel = load_preset('cpu').mapping.mesh_voxel
    runs = [('ground truth', poses)]
    if a.trajectory:
        stamps, est = read_tum_trajectory(a.trajectory)
        alignment = evaluate_trajectory(stamps, est, gt_stamps, gt_poses).alignment
        runs.append((a.trajectory, [alignment @ est[int(np.argmin(np.abs(stamps - f.stamp)))] for f in frames]))
    print(f'\ninput depth fused at {voxel} m, against the GT mesh culled to the views')
    for name, at in runs:
        m = fused_depth_f1(frames, at, culled, voxel)
        print(f'{name:40s} F1 {m["f1_1cm"]:.3f}  precision {m["precision_1cm"]:.3f}  recall {m["recall_1cm"]:.3f}',
              flush=True)


if __name__ == '__main__':
    main()
