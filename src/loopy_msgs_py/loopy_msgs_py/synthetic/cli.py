"""loopy-generate: a synthetic RGB-D loop through a procedural room, in TUM layout."""
from __future__ import annotations

import argparse
import sys

from .generate import SequenceSpec, generate_sequence


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='loopy-generate', description=__doc__)
    ap.add_argument('out', help='output folder (TUM layout + gt_mesh.ply + intrinsics.yaml)')
    ap.add_argument('--frames', type=int, default=300)
    ap.add_argument('--width', type=int, default=320)
    ap.add_argument('--height', type=int, default=240)
    ap.add_argument('--fps', type=float, default=30.0)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--no-noise', action='store_true', help='exact depth (no Kinect-like noise)')
    ap.add_argument('--loop-frames', type=int, default=0,
                    help='frames of the whole loop (default: --frames); more writes the first part of a slower loop')
    a = ap.parse_args(argv)
    spec = SequenceSpec(frames=a.frames, width=a.width, height=a.height, fps=a.fps, seed=a.seed, noise=not a.no_noise,
                        loop_frames=a.loop_frames)

    def progress(i, n):
        if i % 50 == 0 or i == n:
            print(f'rendered {i}/{n} frames', file=sys.stderr)
    out = generate_sequence(a.out, spec, progress)
    print(out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
