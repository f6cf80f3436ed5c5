"""loopy-train-vocabulary: trains the shipped ORB vocabulary on generated rooms (not the bundled bag's).

Deterministic from the seed; the default output is the file the loop closer loads.
"""
from __future__ import annotations

import argparse
import sys
import time

from loopy_msgs_py.synthetic.generate import SequenceSpec
from loopy_msgs_py.synthetic.renderer import RoomRenderer
from loopy_msgs_py.synthetic.room import build_room
from loopy_msgs_py.synthetic.trajectory import loop_trajectory

from .place_recognition import orb_descriptors
from .vocabulary import DEFAULT_VOCABULARY, Vocabulary


def training_descriptors(seeds=(201, 202, 203, 204), views: int = 24, n_features: int = 1000):
    spec = SequenceSpec()
    intr = spec.intrinsics()
    out = []
    for seed in seeds:
        renderer = RoomRenderer(build_room(seed), intr)
        for T in loop_trajectory(views, seed=seed):
            rgb, _, _ = renderer.render(T)
            out.append(orb_descriptors(rgb, n_features))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='loopy-train-vocabulary', description=__doc__)
    ap.add_argument('--out', default=str(DEFAULT_VOCABULARY))
    ap.add_argument('--k', type=int, default=10, help='branching factor')
    ap.add_argument('--depth', type=int, default=4, help='tree depth (k^depth words at most)')
    ap.add_argument('--views', type=int, default=24, help='views per generated room')
    ap.add_argument('--seed', type=int, default=0)
    a = ap.parse_args(argv)
    t0 = time.monotonic()
    per_image = training_descriptors(views=a.views)
    voc = Vocabulary.train(per_image, a.k, a.depth, a.seed)
    voc.save(a.out)
    print(f'{voc.words} words from {sum(len(d) for d in per_image)} descriptors of {len(per_image)} images '
          f'in {time.monotonic() - t0:.1f} s -> {a.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
