"""Tracking loss and relocalization on the bundled bag (or another clean bag), offline (loopy-offline's
sessions, lockstep order, cpu preset, loop closure, no end of capture).

Writes the clean, covered and kidnap bags (loopy-bag faults), runs each, and prints per bag: the frames lost,
the relocalizations and the frames each needed, the submap chains, the loops accepted, the ATE of the whole
trajectory and the ATE of the frames after the fault (the whole trajectory aligned, the error of those frames),
beside the clean run's over the same frames. The issue's target: within 2 cm of the clean run's. Also, free of
any alignment, the RMSE of the after-fault frames' positions relative to the first frame against the truth's
("from 0"): whether they resume in the map the first frames built, apart from the drift that the loss leaves
uncorrected in the frames before it (on the covered bag no loop spans the loss, so nothing can observe it).

    .venv/bin/python bench/bench_relocalization.py [BAG] [--out DIR] [--faults covered kidnap]
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
for pkg in ('loopy_msgs_py', 'loopy_tracker', 'loopy_mapper', 'loopy_loop_closer'):
    sys.path.insert(0, str(ROOT / 'src' / pkg))

import numpy as np  # noqa: E402

from loopy_msgs_py.bags.bag_io import read_ground_truth  # noqa: E402
from loopy_msgs_py.bags.faults import write_fault_bags  # noqa: E402
from loopy_msgs_py.evaluation.trajectory_metrics import evaluate_trajectory, read_tum_trajectory  # noqa: E402
from loopy_tracker.offline import run_offline  # noqa: E402


def ate_after(run: Path, gt, after_s: float) -> tuple[float, float, float]:
    """(ATE of the whole trajectory, RMSE of the errors of the frames stamped after ``after_s``, RMSE of their
    position relative to the first frame against the truth's)."""
    stamps, poses = read_tum_trajectory(run / 'trajectory.txt')
    rep = evaluate_trajectory(stamps, poses, *gt)
    E, G = np.asarray(poses)[rep.pairs[:, 0]], np.asarray(gt[1])[rep.pairs[:, 1]]
    late = rep.est_stamps > after_s
    rel_e = (np.linalg.inv(E[0]) @ E[late])[:, :3, 3]
    rel_g = (np.linalg.inv(G[0]) @ G[late])[:, :3, 3]
    return rep.ate_rmse_m, rep.rmse_after(after_s), float(np.sqrt(np.mean(np.sum((rel_e - rel_g) ** 2, 1))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('bag', nargs='?', default=str(ROOT / 'bags' / 'synthetic_room_loop'))
    ap.add_argument('--out', default='/tmp/bench_relocalization')
    ap.add_argument('--faults', nargs='*', default=['covered', 'kidnap'])
    ap.add_argument('--reuse-clean', action='store_true', help="keep OUT/clean from an earlier run of this code")
    a = ap.parse_args(argv)
    out = Path(a.out)
    shutil.rmtree(out / 'bags', ignore_errors=True)
    write_fault_bags(a.bag, out / 'bags', only=['clean', *a.faults])      # the same bags each time
    gt_stamps, gt_poses = read_ground_truth(a.bag)
    rows = {}
    for name in ['clean', *a.faults]:
        bag = out / 'bags' / name
        spec = json.loads((bag / 'fault.json').read_text())
        run = out / name
        if name == 'clean' and a.reuse_clean and (run / 'metrics.json').exists():
            rows[name] = (spec, json.loads((run / 'metrics.json').read_text()))
            continue
        shutil.rmtree(run, ignore_errors=True)
        m = run_offline(str(bag), run, 'cpu', loop_closure=True, finalize=False, render_every=0,
                        log=lambda *_: None)
        rows[name] = (spec, m)
    print(f'{"bag":8} {"lost":>5} {"relocs":>6} {"frames to reloc":>16} {"chains":>6} {"loops":>5} {"ATE":>7} '
          f'{"after fault":>11} {"clean after":>11} {"diff":>7} {"from 0":>7} {"clean":>7}')
    for name in a.faults:
        spec, m = rows[name]
        after_s = gt_stamps[spec['frames'][-1]]
        whole, late, rel = ate_after(out / name, (gt_stamps, gt_poses), after_s)
        _, clean_late, clean_rel = ate_after(out / 'clean', (gt_stamps, gt_poses), after_s)
        print(f'{name:8} {m["frames_lost"]:5d} {m["relocalizations"]:6d} {str(m["frames_to_relocalize"]):>16} '
              f'{m["submap_chains"]:6d} {m["loops_accepted"]:5d} {whole * 100:6.2f}c {late * 100:10.2f}c '
              f'{clean_late * 100:10.2f}c {(late - clean_late) * 100:+6.2f}c {rel * 100:6.2f}c {clean_rel * 100:6.2f}c')
    print(f'clean: ATE {rows["clean"][1]["ate_rmse_m"] * 100:.2f} cm, {rows["clean"][1]["frames_lost"]} frames lost, '
          f'{rows["clean"][1]["relocalizations"]} relocalizations')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
