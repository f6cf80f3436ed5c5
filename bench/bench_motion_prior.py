"""The tracker's motion prior alone (chained frame-to-frame RGB-D odometry, no map), per option.

Run: .venv/bin/python bench/bench_motion_prior.py SOURCE [SOURCE ...] [--max-frames N] [--depth-max M]
     [--methods legacy tensor model]
SOURCE is a bag or dataset folder with ground truth (e.g. bags/synthetic_room_loop,
../shared/data/tum_fr1_rpy_qvga). Prints ATE (rigid), Sim(3) scale, failures and ms per frame for each
method and iteration schedule of loopy_tracker.motion_prior.MotionPrior (``model/legacy``: the model aligned
from the legacy odometry's guess, ``model/tensor`` from the tensor one's).
"""
from __future__ import annotations

import argparse
import time

from loopy_msgs_py.evaluation.cli import load_ground_truth
from loopy_msgs_py.evaluation.trajectory_metrics import evaluate_trajectory
from loopy_tracker.motion_prior import MotionPrior
from loopy_tracker.offline import open_frames

OPTIONS = [('tensor', (6, 3, 1), 'legacy'), ('tensor', (10, 5, 3), 'legacy'), ('tensor', (20, 10, 5), 'legacy'),
           ('legacy', (10, 5, 3), 'legacy'), ('legacy', (20, 10, 5), 'legacy'), ('legacy', (40, 20, 10), 'legacy'),
           ('model', (20, 10, 5), 'legacy'), ('model', (10, 5, 3), 'tensor')]


def chain(frames, method, iterations, guess, depth_max):
    prior = MotionPrior('odometry', method, iterations, depth_max=depth_max, guess=guess)
    poses, t = [], time.perf_counter()
    for f in frames:
        poses.append(prior.guess(f.rgb, f.depth, f.intrinsics, poses))
    return poses, (time.perf_counter() - t) / len(frames), prior.odometry_failures


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('sources', nargs='+')
    ap.add_argument('--max-frames', type=int, default=0)
    ap.add_argument('--depth-max', type=float, nargs='*', default=[6.0])
    ap.add_argument('--methods', nargs='*', default=['legacy', 'tensor', 'model'])
    a = ap.parse_args()
    print(f'{"source":28s} {"method":12s} {"iters":11s} {"dmax":>5s} {"ATE cm":>7s} {"scale":>7s} '
          f'{"Sim3 cm":>7s} {"fail":>4s} {"ms/frame":>8s}')
    for src in a.sources:
        frames = list(open_frames(src, a.max_frames))
        gt = load_ground_truth(src)
        for depth_max in a.depth_max:
            for method, iters, guess in [o for o in OPTIONS if o[0] in a.methods]:
                poses, s, fails = chain(frames, method, iters, guess, depth_max)
                label = f'{method}/{guess}' if method == 'model' else method
                r = evaluate_trajectory([f.stamp for f in frames], poses, *gt)
                print(f'{src.rstrip("/").split("/")[-1][:28]:28s} {label:12s} {str(iters):11s} {depth_max:5.1f} '
                      f'{100 * r.ate_rmse_m:7.2f} {r.sim3_scale:7.4f} {100 * r.ate_rmse_sim3_m:7.2f} {fails:4d} '
                      f'{1e3 * s:8.1f}', flush=True)


if __name__ == '__main__':
    main()
