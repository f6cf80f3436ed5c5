"""Timings of the foundation pieces on this machine: conversions, rendering, bags, evaluation.

Run: .venv/bin/python bench/bench_foundation.py
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np


def timed(label: str, fn, repeat: int = 5) -> None:
    fn()
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    dt = (time.perf_counter() - t0) / repeat
    print(f'{label:55s} {dt * 1e3:9.2f} ms')


def main() -> None:
    from loopy_msgs_py.conversions import image, pointcloud
    from loopy_msgs_py.evaluation.trajectory_metrics import evaluate_trajectory
    from loopy_msgs_py.synthetic.generate import SequenceSpec, generate_sequence
    from loopy_msgs_py.synthetic.renderer import RoomRenderer
    from loopy_msgs_py.synthetic.room import build_room
    from loopy_msgs_py.synthetic.trajectory import loop_trajectory

    rng = np.random.default_rng(0)
    for w, h in ((320, 240), (640, 480)):
        rgb = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
        depth = rng.uniform(0.5, 4, (h, w)).astype(np.float32)
        timed(f'rgb8 Image -> numpy -> Image {w}x{h}', lambda: image.image_to_rgb(image.numpy_to_image(rgb, 'rgb8')))
        timed(f'depth 16UC1 round trip {w}x{h}', lambda: image.image_to_depth(image.depth_to_image(depth)))
        timed(f'jpeg encode + decode {w}x{h}', lambda: image.compressed_to_numpy(image.numpy_to_compressed(rgb)))
    n = 100_000
    feats = {'f_geo': rng.normal(size=(n, 32)).astype(np.float32), 'f_col': rng.normal(size=(n, 32)).astype(np.float32)}
    xyz = rng.normal(size=(n, 3)).astype(np.float32)
    timed('PointCloud2 100k points x (3 + 64 floats) round trip',
          lambda: pointcloud.cloud_to_structured(pointcloud.xyz_rgb_to_cloud(xyz, extra=feats)))
    spec = SequenceSpec()
    r = RoomRenderer(build_room(0), spec.intrinsics())
    P = loop_trajectory(300)
    timed('render one synthetic RGB-D frame 320x240', lambda: r.render(P[10]))
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        seq = generate_sequence(Path(tmp) / 's', SequenceSpec(frames=30))
        print(f'{"generate 30 frames 320x240 (render, noise, write)":55s} {(time.perf_counter() - t0) * 1e3:9.2f} ms')
        from loopy_msgs_py.bags.bag_io import read_bag_frames, write_dataset_bag
        from loopy_msgs_py.datasets import open_dataset
        t0 = time.perf_counter()
        write_dataset_bag(open_dataset(seq), Path(tmp) / 'b.mcap')
        print(f'{"write 30-frame raw bag (mcap, zstd)":55s} {(time.perf_counter() - t0) * 1e3:9.2f} ms')
        t0 = time.perf_counter()
        read_bag_frames(Path(tmp) / 'b.mcap')
        print(f'{"read 30-frame raw bag back to frames":55s} {(time.perf_counter() - t0) * 1e3:9.2f} ms')
    s = np.arange(300) / 30
    est = P.copy()
    est[:, :3, 3] += rng.normal(0, 0.01, (300, 3))
    timed('ATE + RPE, 300 poses', lambda: evaluate_trajectory(s, est, s, P))


if __name__ == '__main__':
    main()
