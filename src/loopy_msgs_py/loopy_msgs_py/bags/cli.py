"""loopy-bag: dataset folders to rosbag2 bags (mcap or sqlite3), bags back to folders, and fault bags made from
a clean one (bags/faults.py)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import yaml

from ..datasets import open_dataset
from ..evaluation.trajectory_metrics import write_tum_trajectory
from ..output_files import write_image
from .bag_io import bag_topics, read_bag_frames, write_dataset_bag


def _progress(i, n):
    if i % 100 == 0 or i == n:
        print(f'{i}/{n} frames', file=sys.stderr)


def cmd_convert(a) -> int:
    ds = open_dataset(a.dataset, a.layout)
    if a.max_frames:
        for attr in ('rgb_paths', 'depth_paths', 'stamps', 'gt_poses'):
            setattr(ds, attr, getattr(ds, attr)[:a.max_frames])
    out = write_dataset_bag(ds, a.out, a.storage, a.depth_encoding, a.compressed, a.color_format,
                            a.jpeg_quality, _progress)
    mesh = Path(a.dataset) / 'gt_mesh.ply'
    if mesh.exists() and out.is_dir():
        (out / 'gt_mesh.ply').write_bytes(mesh.read_bytes())
    print(out)
    return 0


def cmd_info(a) -> int:
    for topic, (msgtype, n) in sorted(bag_topics(a.bag).items()):
        print(f'{topic:45s} {msgtype:35s} {n}')
    return 0


def cmd_export(a) -> int:
    """Bag -> TUM layout (rgb/, depth/ at factor 5000, groundtruth.txt, intrinsics.yaml)."""
    frames, intr = read_bag_frames(a.bag)
    out = Path(a.out)
    (out / 'rgb').mkdir(parents=True, exist_ok=True)
    (out / 'depth').mkdir(parents=True, exist_ok=True)
    rgb_l, dep_l = [], []
    for f in frames:
        name = f'{f.stamp:.6f}.png'
        write_image(out / 'rgb' / name, f.rgb[..., ::-1])
        write_image(out / 'depth' / name, np.clip(np.rint(f.depth * 5000), 0, 65535).astype(np.uint16))
        rgb_l.append(f'{f.stamp:.6f} rgb/{name}')
        dep_l.append(f'{f.stamp:.6f} depth/{name}')
    (out / 'rgb.txt').write_text('\n'.join(rgb_l) + '\n')
    (out / 'depth.txt').write_text('\n'.join(dep_l) + '\n')
    with_gt = [f for f in frames if f.gt_pose is not None]
    if with_gt:
        write_tum_trajectory(out / 'groundtruth.txt', [f.stamp for f in with_gt], [f.gt_pose for f in with_gt])
    if intr is not None:
        (out / 'intrinsics.yaml').write_text(yaml.safe_dump(intr.to_dict(), sort_keys=False))
    print(f'{len(frames)} frames -> {out}')
    return 0


def cmd_faults(a) -> int:
    from .faults import write_fault_bags
    for path in write_fault_bags(a.source, a.out_dir, a.at, a.only, a.max_frames):
        print(path)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='loopy-bag', description=__doc__)
    sub = ap.add_subparsers(dest='cmd', required=True)
    c = sub.add_parser('convert', help='dataset folder (TUM, Replica, ScanNet) -> bag')
    c.add_argument('dataset')
    c.add_argument('out', help='bag folder, or a .mcap file')
    c.add_argument('--layout', choices=['tum', 'replica', 'scannet'], help='default: detected')
    c.add_argument('--storage', choices=['mcap', 'sqlite3'], default='mcap')
    c.add_argument('--depth-encoding', choices=['16UC1', '32FC1'], default='16UC1')
    c.add_argument('--compressed', action='store_true',
                   help='store .../compressed colour and .../compressedDepth png depth instead of raw images')
    c.add_argument('--color-format', choices=['jpeg', 'png'], default='jpeg')
    c.add_argument('--jpeg-quality', type=int, default=90)
    c.add_argument('--max-frames', type=int, default=0)
    c.set_defaults(func=cmd_convert)
    i = sub.add_parser('info', help='topics, types and counts')
    i.add_argument('bag')
    i.set_defaults(func=cmd_info)
    e = sub.add_parser('export', help='bag -> TUM layout folder')
    e.add_argument('bag')
    e.add_argument('out')
    e.set_defaults(func=cmd_export)
    f = sub.add_parser('faults', help='one bag per input fault from a clean bag, each with a fault.json sidecar')
    f.add_argument('source', help='clean camera bag')
    f.add_argument('out_dir')
    f.add_argument('--at', type=int, default=None, help='first faulty frame (default: a third into the bag)')
    f.add_argument('--only', nargs='*', default=None, metavar='FAULT', help='write only these faults (the tracking-loss bags covered and kidnap only when named)')
    f.add_argument('--max-frames', type=int, default=0, help="use the source's first N frames (0: all)")
    f.set_defaults(func=cmd_faults)
    a = ap.parse_args(argv)
    return a.func(a)


if __name__ == '__main__':
    sys.exit(main())
