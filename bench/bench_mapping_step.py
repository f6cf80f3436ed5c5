"""Mapping steps on CPU: seconds per step and, with --profile, torch.profiler's table of the last steps.

Run: .venv/bin/python bench/bench_mapping_step.py [--bag bags/synthetic_room_loop] [--frames 40] [--preset cpu]
     [--threads 1] [--profile]
Maps the first frames of the bag at their ground-truth poses (timing only: the SLAM never does this) on the
graph's schedule (a mapping step every map_every frames, a submap at 0.3 m or 20 deg) and prints the mean
and median seconds of the steps after the first (the first runs mapping_first_iters).
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from loopy_mapper.mapping_session import MappingSession
from loopy_mapper.submap import needs_new_submap
from loopy_msgs_py.bags.bag_io import read_bag_frames, read_ground_truth
from loopy_msgs_py.mapping_schedule import MappingSchedule
from loopy_msgs_py.slam_config import load_preset


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--bag', default='bags/synthetic_room_loop')
    ap.add_argument('--frames', type=int, default=40)
    ap.add_argument('--preset', default='cpu')
    ap.add_argument('--threads', type=int, default=1)
    ap.add_argument('--profile', action='store_true', help="torch.profiler's table over the last 30 frames")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    frames, _ = read_bag_frames(a.bag)
    _, gt = read_ground_truth(a.bag)
    session = MappingSession(load_preset(a.preset))
    schedule = MappingSchedule(session.cfg.mapping.every, session.cfg.mapping.keyframe_every)
    keyframe, steps, prof = None, [], None
    for k, f in enumerate(list(frames)[:a.frames]):
        new = keyframe is None or needs_new_submap(gt[k], keyframe, 0.3, 20.0)
        keyframe = gt[k] if new else keyframe
        if a.profile and k == max(a.frames - 30, 1):
            prof = torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU])
            prof.__enter__()
        t = time.perf_counter()
        if session.add_frame(int(f.stamp * 1e9), f.rgb, f.depth, f.intrinsics, gt[k], schedule.step(k, new)):
            steps.append(time.perf_counter() - t)
    if prof is not None:
        prof.__exit__(None, None, None)
        print(prof.key_averages().table(sort_by='self_cpu_time_total', row_limit=25))
    s = np.array(steps[1:])
    print(f'{len(s)} mapping steps after the first: mean {s.mean():.3f} s, median {np.median(s):.3f} s '
          f'(first {steps[0]:.2f} s)')


if __name__ == '__main__':
    main()
