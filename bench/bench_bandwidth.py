"""Bandwidth each graph topic needs per second of camera time, from a run's recorded output.mcap: what a link
between a robot running the tracker and a workstation running the mapper and loop closer must carry.

    .venv/bin/python bench/bench_bandwidth.py OUT_DIR/output.mcap [--camera-s S]

The camera time defaults to the span of /loopy/pose stamps. Camera input is not in output.mcap (the launcher
excludes it). It also prints the share of the active-submap model's rows that changed since the model before
(same submap): what a stream of only the changes would still send."""
from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from loopy_msgs_py import topics
from loopy_msgs_py.bags.bag_io import iter_bag
from loopy_msgs_py.conversions.model import msg_to_cloud_state
from loopy_msgs_py.conversions.pose import stamp_to_ns

# what crosses the link when the tracker runs apart from the mapper and loop closer
TRACKER_TO_MAPPER = (topics.TRACKED_FRAMES, topics.KEYFRAMES)
MAPPER_TO_TRACKER = (topics.ACTIVE_SUBMAP_MODEL, topics.ACTIVE_SUBMAP_DECODERS, topics.CORRECTIONS)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('bag')
    ap.add_argument('--camera-s', type=float, default=0.0)
    a = ap.parse_args()
    size, count, stamps, changed, model = defaultdict(int), defaultdict(int), [], [], None
    for m in iter_bag(a.bag):
        size[m.topic] += len(m.data)
        count[m.topic] += 1
        if m.topic == topics.POSE:
            stamps.append(stamp_to_ns(m.decode().header.stamp))
        if m.topic == topics.ACTIVE_SUBMAP_MODEL:
            msg = m.decode()
            state = msg_to_cloud_state(msg)
            if model is not None and model[0] == msg.header.frame_id:
                changed.append(changed_rows(model[1], state))
            model = (msg.header.frame_id, state)
    span = a.camera_s or (max(stamps) - min(stamps)) * 1e-9 * len(stamps) / max(len(stamps) - 1, 1)
    print(f'camera time {span:.1f} s, {len(stamps)} frames')
    print(f'{"topic":45s} {"msgs":>6s} {"MB":>9s} {"kB/s":>9s}')
    for topic in sorted(size, key=size.get, reverse=True):
        print(f'{topic:45s} {count[topic]:6d} {size[topic] / 1e6:9.2f} {size[topic] / span / 1e3:9.1f}')
    for name, group in (('tracker -> mapper', TRACKER_TO_MAPPER), ('mapper -> tracker', MAPPER_TO_TRACKER)):
        total = sum(size[t] for t in group)
        print(f'{name}: {total / span / 1e6:.3f} MB/s ({total * 8 / span / 1e6:.2f} Mbit/s)')
    if changed:
        print(f'model rows changed since the model before (same submap, {len(changed)} pairs): median '
              f'{np.median(changed):.1%}, min {np.min(changed):.1%}')


def changed_rows(before: dict[str, np.ndarray], after: dict[str, np.ndarray]) -> float:
    """Share of ``after``'s rows that a stream of changes would carry: new points and any point whose
    features differ in any bit."""
    n = len(before['positions'])
    same = np.all(before['f_geo'] == after['f_geo'][:n], 1) & np.all(before['f_col'] == after['f_col'][:n], 1)
    return 1.0 - same.sum() / len(after['positions'])


if __name__ == '__main__':
    main()
