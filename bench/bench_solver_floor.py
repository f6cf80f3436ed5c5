"""The neural pose solver's floor: how far from a frame's true pose it ends against a map built at true poses.

Run: .venv/bin/python bench/bench_solver_floor.py SOURCE [--frames 40] [--trajectory RUN/trajectory.txt]
     [--config NAME:key=value,key=value ...]
SOURCE is a bag or dataset folder with ground truth (bags/synthetic_room_loop, ../shared/data/tum_fr1_rpy_qvga).
The first frames are mapped (cpu preset, MappingSession) at their ground-truth poses, or at the poses of
``--trajectory`` (a run's own, so that map and poses agree whatever the ground truth's error). Each frame that is
not mapped is then tracked (FrameTracker, once per ``--config``) against the model of the frame mapped
``lockstep_model_lag`` frames before it, as lockstep tracks it: from its pose, and from that pose moved by
about 9 mm and 0.45 deg. Prints, per config, the median and 90th percentile of where the solver ends (mm, deg
from the pose). A solver that had no floor would end at 0 from both starts; the prior it refines has a
frame-to-frame error (RPE) of 6 mm on fr1/rpy. Ground truth is used to build the map and score only: the SLAM
never does this.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from loopy_mapper.frame import prepare_frame
from loopy_mapper.mapping_session import MappingSession
from loopy_msgs_py.evaluation.trajectory_metrics import read_tum_trajectory
from loopy_msgs_py.mapping_schedule import MappingSchedule
from loopy_msgs_py.slam_config import load_preset
from loopy_msgs_py.undistortion import Undistortion
from loopy_tracker.session import TrackingSession, pose_step
from loopy_tracker.tracking import FrameTracker, apply_increment

RECIPE = 'tracking_depth=surface,tracking_pixel_sampling=uniform'   # deviation 31's remedies, less the std


def frames_with_poses(source: str, n: int, trajectory: str | None):
    from loopy_msgs_py.evaluation.cli import is_bag
    if is_bag(Path(source)):
        from loopy_msgs_py.bags.bag_io import read_bag_frames, read_ground_truth
        frames = list(read_bag_frames(source)[0])[:n]
        poses = list(read_ground_truth(source)[1][:n])
    else:
        from loopy_msgs_py.datasets import open_dataset
        ds = open_dataset(source)
        frames = [ds[i] for i in range(n)]
        poses = [f.gt_pose for f in frames]
    if trajectory:
        poses = list(read_tum_trajectory(trajectory)[1][:n])
    first = np.linalg.inv(poses[0])
    return frames, [first @ T for T in poses]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('source')
    ap.add_argument('--frames', type=int, default=40)
    ap.add_argument('--trajectory', default=None)
    ap.add_argument('--config', nargs='*', default=[f'recipe_sigma1m:{RECIPE},tracking_depth_sigma=1.0',
                                                    f'recipe_sigma2cm:{RECIPE},tracking_depth_sigma=0.02',
                                                    f'depth_only:{RECIPE},tracking_depth_sigma=0.02,lambda_t=0',
                                                    'cpu_preset:'])
    a = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    base = {'mapping_surface_weight': '1.0'}
    cfg = load_preset('cpu', base, strict=True)
    configs = {}
    for spec in a.config:
        name, _, kvs = spec.partition(':')
        configs[name] = FrameTracker(load_preset('cpu', {**base, **dict(kv.split('=', 1) for kv in kvs.split(',')
                                                                           if kv)}, strict=True))
    frames, poses = frames_with_poses(a.source, a.frames, a.trajectory)
    undistort = Undistortion()
    mapper, models = MappingSession(cfg), []
    as_model = TrackingSession(cfg).make_model
    schedule = MappingSchedule(cfg.mapping.every, cfg.mapping.keyframe_every)
    lag, rng = cfg.tracking.lockstep_model_lag, np.random.default_rng(0)
    ends = {name: [] for name in configs}
    for k, (f, T) in enumerate(zip(frames, poses)):
        rgb, depth, intr = undistort(f.rgb, f.depth, f.intrinsics)
        usable = [m for i, m in models if i < max(k - lag, 1)]     # lockstep: mapped before frame k - lag
        if usable and k % cfg.mapping.every:
            model = usable[-1]
            pf = prepare_frame(rgb, depth, intr, cfg.points, cfg.device)
            d = np.r_[rng.normal(size=3) * np.radians(0.5), rng.normal(size=3) * 0.01] / np.sqrt(3)
            for name, tracker in configs.items():
                with torch.enable_grad():
                    at = tracker.track(model.cloud, model.decoders, pf, T).T_wc
                    moved = tracker.track(model.cloud, model.decoders, pf, apply_increment(T, d)).T_wc
                ends[name].append((*pose_step(T, at), *pose_step(T, moved), *pose_step(T, apply_increment(T, d))))
        if mapper.add_frame(int(f.stamp * 1e9), rgb, depth, intr, T, schedule.step(k, k == 0), 0) is not None:
            sub = mapper.submaps.active
            models.append((k, as_model(sub.cloud.state(), mapper.decoders.arrays(), sub.id, 0)))
    print(f'{a.source}: {a.frames} frames mapped at {"the run" if a.trajectory else "ground-truth"} poses, '
          f'{len(next(iter(ends.values())))} tracked at lag {lag}')
    for name, e in ends.items():
        e = np.array(e) * [1000, 1, 1000, 1, 1000, 1]
        print(f'{name:16s} from the pose: {np.median(e[:, 0]):5.1f} mm (p90 {np.percentile(e[:, 0], 90):5.1f}) '
              f'{np.median(e[:, 1]):5.2f} deg | from {np.median(e[:, 4]):.1f} mm {np.median(e[:, 5]):.2f} deg off: '
              f'{np.median(e[:, 2]):5.1f} mm (p90 {np.percentile(e[:, 2], 90):5.1f}) {np.median(e[:, 3]):5.2f} deg',
              flush=True)


if __name__ == '__main__':
    main()
