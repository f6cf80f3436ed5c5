"""Soak: a long loop through the whole graph live, the memory of every node sampled as it runs.

Run: .venv/bin/python bench/bench_soak.py [--laps 10] [--bag bags/synthetic_room_loop] [--rate 1] [--out soak]
     [--every 5]
Writes a bag of several laps of a closed loop (the bundled bag is one: its last frame is 1.7 cm from its first),
stamps running on, as compressed images (loopy-generate renders about a frame a second here, too slow for
3,000), replays it live (loopy-slam run --rate R --no-finalize), samples VmRSS of each node every few seconds
from /proc, and writes OUT/rss.csv and OUT/rss.png. Prints, per node, RSS after the first lap and at the end and its growth after the first lap in
MB per 1,000 frames of the bag, the map's own size at the end, and whether every frame is accounted for
(tracked, superseded by a newer one in live mode, rejected, lost by tracking, never received by the tracker, or
received without a depth image to pair with).
"""
from __future__ import annotations

import argparse
import csv
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

from loopy_msgs_py.bags.bag_io import read_bag_frames, write_dataset_bag
from loopy_msgs_py.datasets.frame import Frame

VENV_BIN = Path(sys.executable).parent
NODES = ('tracker_node', 'mapper_node', 'loop_closer_node')


class Laps:
    """The frames of a closed loop, ``laps`` times over, stamps running on at the loop's frame spacing."""

    def __init__(self, frames: list[Frame], laps: int):
        self.frames, self.laps = frames, laps
        self.intrinsics = frames[0].intrinsics
        self.dt = (frames[-1].stamp - frames[0].stamp) / max(len(frames) - 1, 1)

    def __len__(self) -> int:
        return len(self.frames) * self.laps

    def __getitem__(self, i: int) -> Frame:
        f = self.frames[i % len(self.frames)]
        return Frame(i, self.frames[0].stamp + i * self.dt, f.rgb, f.depth, f.intrinsics, f.gt_pose)


def rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--laps', type=int, default=10)
    ap.add_argument('--bag', default=str(Path(__file__).resolve().parents[1] / 'bags' / 'synthetic_room_loop'))
    ap.add_argument('--rate', type=float, default=1.0)
    ap.add_argument('--every', type=float, default=5.0, help='seconds between memory samples')
    ap.add_argument('--out', default='soak')
    a = ap.parse_args()
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    bag, run = out / 'bag', out / 'run'
    lap = read_bag_frames(a.bag)[0]
    laps = Laps(lap, a.laps)
    fps = 1.0 / laps.dt
    a.loop_frames, a.frames = len(lap), len(laps)
    if not bag.exists():
        write_dataset_bag(laps, bag, compressed_images=True)
    shutil.rmtree(run, ignore_errors=True)
    proc = subprocess.Popen([str(VENV_BIN / 'loopy-slam'), 'run', '--bag', str(bag), '--preset', 'cpu', '--out',
                             str(run), '--rate', str(a.rate), '--no-finalize'], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    pids_file, player_log = run / 'logs' / 'pids.json', run / 'logs' / 'player.log'
    while proc.poll() is None and not (player_log.exists() and 'readers ready' in player_log.read_text()):
        time.sleep(0.5)
    t0 = time.monotonic()
    pids = json.loads(pids_file.read_text()) if pids_file.exists() else {}
    rows = []
    while proc.poll() is None:
        t = time.monotonic() - t0
        rows.append([round(t, 1), round(t * fps * a.rate)] +
                    [rss_mb(pids[n]) if n in pids else None for n in NODES])
        if player_log.exists() and 'finished' in player_log.read_text():
            break
        time.sleep(a.every)
    stdout, _ = proc.communicate()
    m = json.loads((run / 'metrics.json').read_text())
    with open(out / 'rss.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(['t_s', 'bag_frame', *NODES])
        w.writerows(rows)
    lap_t = a.loop_frames / fps / a.rate
    counted = ('frames_tracked', 'frames_superseded', 'frames_rejected', 'frames_lost', 'frames_not_received',
               'frames_unpaired')
    print(f"frames in {m['frames_in']}, " + ', '.join(f"{k[7:].replace('_', ' ')} {m.get(k, 0)}" for k in counted) +
          f", unaccounted {m['frames_in'] - sum(m.get(k, 0) for k in counted)}")
    for i, n in enumerate(NODES):
        series = [(r[0], r[1], r[2 + i]) for r in rows if r[2 + i] is not None]
        after = [s for s in series if s[0] >= lap_t]
        if len(after) < 2:
            print(f'{n}: too few samples after the first lap')
            continue
        (_, f1, m1), (_, f2, m2) = after[0], after[-1]
        print(f'{n}: {m1:.0f} MB after the first lap, {m2:.0f} MB at the end, '
              f'{(m2 - m1) / max(f2 - f1, 1) * 1000:+.1f} MB per 1,000 frames after it; peak '
              f'{max(s[2] for s in series):.0f} MB')
    print(f"map: {m.get('submaps')} submaps; wall {m['wall_s']:.0f} s")
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for i, n in enumerate(NODES):
        ax.plot([r[1] for r in rows], [r[2 + i] for r in rows], label=n)
    for lap in range(a.loop_frames, a.frames, a.loop_frames):
        ax.axvline(lap, color='0.85', lw=0.8)
    ax.set_xlabel('bag frame (live, rate %g)' % a.rate)
    ax.set_ylabel('RSS (MB)')
    ax.legend()
    ax.set_title(f'Loopy soak: {a.frames} frames, laps of {a.loop_frames}')
    fig.tight_layout()
    fig.savefig(out / 'rss.png', dpi=110)
    print(f'{out / "rss.csv"}, {out / "rss.png"}')


if __name__ == '__main__':
    main()
