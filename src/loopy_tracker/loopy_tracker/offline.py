"""loopy-offline: track and map one growing neural point cloud over a sequence, without ROS.

No submaps and no loop closure yet (those come with the graph); the SLAM never reads ground truth: the
first pose is the identity (or --start-pose), and evaluation aligns the trajectory afterwards.
"""
from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from loopy_mapper.config import load_preset
from loopy_mapper.decoders import make_decoders
from loopy_mapper.frame import prepare_frame
from loopy_mapper.mapping import Mapper
from loopy_mapper.rendering import render_frame

from .motion_prior import MotionPrior
from .tracking import FrameTracker


def open_frames(path: str, max_frames: int = 0):
    """Frames of a bag (folder with metadata.yaml or .mcap) or a dataset folder, without their GT poses."""
    from loopy_msgs_py.evaluation.cli import is_bag
    p = Path(path)
    if is_bag(p):
        from loopy_msgs_py.bags.bag_io import read_bag_frames
        frames, _ = read_bag_frames(p)
    else:
        from loopy_msgs_py.datasets import open_dataset
        frames = open_dataset(p)
    n = len(frames) if not max_frames else min(max_frames, len(frames))
    for i in range(n):
        f = frames[i]
        f.gt_pose = None          # the SLAM never sees ground truth
        yield f


def run_offline(source: str, out: Path, preset: str = 'cpu', device: str = 'cpu', max_frames: int = 0,
                render_every: int = 50, start_pose: np.ndarray | None = None, overrides: dict | None = None,
                log=print) -> dict:
    cfg = load_preset(preset, overrides)
    cfg.device = device
    torch.manual_seed(cfg.seed)
    out.mkdir(parents=True, exist_ok=True)
    decoders = make_decoders(cfg.points.feature_dim, cfg.seed, device)
    mapper = Mapper(cfg, decoders)
    tracker = FrameTracker(cfg)
    prior = MotionPrior(cfg.tracking.init)
    stamps, poses, kept = [], [], {}
    track_log = ['frame,stamp,loss,valid_rays']
    t_track = t_map = 0.0
    n_track_iters = n_map_iters = 0
    t0 = time.monotonic()
    for k, f in enumerate(open_frames(source, max_frames)):
        pf = prepare_frame(f.rgb, f.depth, f.intrinsics, cfg.points, device)
        guess = prior.guess(f.rgb, f.depth, f.intrinsics, poses)
        if k == 0:
            T = np.eye(4) if start_pose is None else start_pose
            iters = cfg.mapping.first_iters
        else:
            ts = time.monotonic()
            res = tracker.track(mapper.cloud, decoders, pf, guess)
            T = res.T_wc
            track_log.append(f'{k},{f.stamp:.6f},{res.loss:.6f},{res.valid_rays}')
            t_track += time.monotonic() - ts
            n_track_iters += cfg.tracking.iters
            iters = cfg.mapping.iters
        if k % cfg.mapping.every == 0:
            ts = time.monotonic()
            info = mapper.map(pf, T, k, iters=iters, is_keyframe=k % cfg.mapping.keyframe_every == 0)
            t_map += time.monotonic() - ts
            n_map_iters += iters
            if k % (cfg.mapping.every * 10) == 0:
                log(f'frame {k}: {info["points"]} points, map loss {info["loss"]:.4f}, '
                    f'{(time.monotonic() - t0) / (k + 1):.2f} s/frame')
        stamps.append(f.stamp)
        poses.append(T)
        if render_every and k % render_every == 0:
            kept[k] = pf
    wall = time.monotonic() - t0
    from loopy_msgs_py.evaluation.trajectory_metrics import write_tum_trajectory
    write_tum_trajectory(out / 'trajectory.txt', stamps, poses)
    (out / 'tracking.csv').write_text('\n'.join(track_log) + '\n')
    renders = out / 'renders'
    renders.mkdir(exist_ok=True)
    for k, pf in kept.items():
        depth, color, _ = render_frame(mapper.cloud, decoders, pf, poses[k], cfg.render)
        cv2.imwrite(str(renders / f'{k:05d}_color.png'), color[..., ::-1])
        cv2.imwrite(str(renders / f'{k:05d}_depth.png'), np.clip(depth * 1000, 0, 65535).astype(np.uint16))
        cv2.imwrite(str(renders / f'{k:05d}_input.png'), pf.rgb_u8[..., ::-1])
    n = len(poses)
    metrics = {'frames': n, 'wall_s': wall, 's_per_frame': wall / max(n, 1), 'points': len(mapper.cloud),
               'track_ms_per_iter': 1e3 * t_track / max(n_track_iters, 1),
               'map_ms_per_iter': 1e3 * t_map / max(n_map_iters, 1),
               'odometry_failures': prior.odometry_failures,
               'peak_rss_mb': resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 'preset': preset,
               'device': device}
    (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    return metrics


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='loopy-offline', description=__doc__)
    ap.add_argument('source', help='dataset folder (TUM, Replica, ScanNet) or bag')
    ap.add_argument('--preset', default='cpu')
    ap.add_argument('--out', required=True)
    ap.add_argument('--device', default='cuda' if torch.cuda.is_available() else 'cpu')
    ap.add_argument('--max-frames', type=int, default=0)
    ap.add_argument('--render-every', type=int, default=50, help='render every Nth frame (0: none)')
    ap.add_argument('--threads', type=int, default=0, help='torch threads (0: leave as is)')
    ap.add_argument('--set', nargs='*', default=[], metavar='KEY=VALUE',
                    help='override preset values, e.g. tracking.iters=30 mapping_pixels=3000')
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    overrides = dict(kv.split('=', 1) for kv in a.set)
    m = run_offline(a.source, Path(a.out), a.preset, a.device, a.max_frames, a.render_every, overrides=overrides,
                    log=lambda s: print(s, file=sys.stderr))
    print(json.dumps(m, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
