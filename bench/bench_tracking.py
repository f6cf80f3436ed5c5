"""Tracking ablation on the product's sessions: loopy-offline --no-loop-closure with --tracking odometry / neural.

Run: .venv/bin/python bench/bench_tracking.py SOURCE [SOURCE ...] [--max-frames N] [--preset cpu]
     [--set key=value ...]
SOURCE is a bag or dataset folder with ground truth (bags/synthetic_room_loop, ../shared/data/tum_fr1_rpy_qvga).
Prints, per source and mode: ATE, Sim(3) scale, RPE, frames where the pose is the prior's, solver iterations and
seconds per tracked frame, mapping seconds per step, and the whole run's seconds per frame.
"""
from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import torch

from loopy_tracker.offline import run_offline


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('sources', nargs='+')
    ap.add_argument('--max-frames', type=int, default=0)
    ap.add_argument('--preset', default='cpu')
    ap.add_argument('--modes', nargs='*', default=['odometry', 'neural'])
    ap.add_argument('--set', nargs='*', default=[], metavar='KEY=VALUE')
    a = ap.parse_args()
    torch.set_num_threads(1)
    overrides = dict(kv.split('=', 1) for kv in a.set)
    print(f'{"source":24s} {"mode":9s} {"ATE cm":>7s} {"scale":>7s} {"RPE mm":>7s} {"RPE deg":>7s} {"fallbk":>6s} '
          f'{"iters":>5s} {"track s":>7s} {"map s":>6s} {"s/frame":>7s}')
    for src in a.sources:
        for mode in a.modes:
            with tempfile.TemporaryDirectory() as tmp:
                m = run_offline(src, Path(tmp), a.preset, max_frames=a.max_frames, render_every=0,
                                overrides=overrides, tracking=mode, loop_closure=False, finalize=False,
                                log=lambda s: None)
            print(f'{src.rstrip("/").split("/")[-1][:24]:24s} {mode:9s} {100 * m["ate_rmse_m"]:7.2f} '
                  f'{m["sim3_scale"]:7.4f} {1e3 * m["rpe_trans_rmse_m"]:7.2f} {m["rpe_rot_rmse_deg"]:7.3f} '
                  f'{m["frames_fallback"]:6d} {m["track_iters_mean"]:5.1f} {m["track_s_mean"]:7.3f} '
                  f'{m["map_s_mean"]:6.2f} {1 / m["capture_fps"]:7.2f}', flush=True)


if __name__ == '__main__':
    main()
