"""End-of-capture timings on CPU: feature fusion, refinement, renders and meshing.

Run: .venv/bin/python bench/bench_finalize.py [--bag bags/synthetic_room_loop] [--frames 60] [--preset cpu]
     [--set key=value ...] [--no-finalize] [--profile]
Maps the first frames of the bag with their ground-truth poses (timing only: the SLAM never does this),
starting a submap whenever the camera moved 0.3 m or 20 deg, then runs MappingSession.finalize and prints
its figures (points before / after fusion, PSNR before / after refinement, seconds per stage), and the
process's resident memory (now and its peak) after each stage. It also prints the mean and median seconds
of the mapping steps after the first (the first runs mapping_first_iters); ``--profile`` adds torch.profiler's
table of the last 30 frames' mapping, ``--no-finalize`` stops after the mapping.
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from loopy_mapper.mapping_session import MappingSession
from loopy_mapper.submap import needs_new_submap
from loopy_msgs_py.bags.bag_io import read_bag_frames, read_ground_truth
from loopy_msgs_py.mapping_schedule import MappingSchedule
from loopy_msgs_py.slam_config import load_preset


def memory() -> str:
    status = dict(line.split(':', 1) for line in open('/proc/self/status').read().splitlines() if ':' in line)
    return f'RSS {int(status["VmRSS"].split()[0]) / 1024:.0f} MB, peak {int(status["VmHWM"].split()[0]) / 1024:.0f} MB'


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--bag', default='bags/synthetic_room_loop')
    ap.add_argument('--frames', type=int, default=60)
    ap.add_argument('--preset', default='cpu')
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--set', nargs='*', default=[], metavar='KEY=VALUE', help='preset overrides, e.g. refine_iters=600')
    ap.add_argument('--no-finalize', action='store_true')
    ap.add_argument('--profile', action='store_true', help="torch.profiler's table of the last 30 frames' mapping")
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    frames, _ = read_bag_frames(a.bag)
    _, gt = read_ground_truth(a.bag)
    session = MappingSession(load_preset(a.preset, dict(kv.split('=', 1) for kv in a.set), strict=True))
    keyframe, steps, prof = None, [], None
    schedule = MappingSchedule(session.cfg.mapping.every, session.cfg.mapping.keyframe_every)
    t0 = time.monotonic()
    for k, f in enumerate(list(frames)[:a.frames]):
        new = keyframe is None or needs_new_submap(gt[k], keyframe, 0.3, 20.0)
        keyframe = gt[k] if new else keyframe
        if a.profile and k == max(a.frames - 30, 1):
            prof = torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU])
            prof.__enter__()
        t = time.monotonic()
        if session.add_frame(int(f.stamp * 1e9), f.rgb, f.depth, f.intrinsics, gt[k], schedule.step(k, new)):
            steps.append(time.monotonic() - t)
    mapping_s = time.monotonic() - t0
    if prof is not None:
        prof.__exit__(None, None, None)
        print(prof.key_averages().table(sort_by='self_cpu_time_total', row_limit=25))
    s = np.array(steps[1:] or [np.nan])
    print(f'{len(steps)} mapping steps: after the first, mean {s.mean():.3f} s, median {np.median(s):.3f} s '
          f'(the first {steps[0]:.2f} s)')
    if a.no_finalize:
        return
    t0 = time.monotonic()
    print(f'mapped: {memory()}')
    mesh, stats, _, _ = session.finalize(lambda text: print(f'{text}: {memory()}', flush=True))
    stats['finalize_s'] = time.monotonic() - t0
    print(f'{a.frames} frames mapped in {mapping_s:.0f} s into {len(session.submaps.submaps)} submaps')
    print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in stats.items()}, indent=2))


if __name__ == '__main__':
    main()
