"""loopy-eval: trajectory, reconstruction and rendering metrics in one JSON report."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d

from .image_metrics import psnr, ssim
from .mesh_metrics import depth_l1, mesh_metrics
from .plot import plot_trajectory_top_down
from .trajectory_metrics import evaluate_trajectory, read_tum_trajectory


def is_bag(path: Path) -> bool:
    return path.suffix in ('.mcap', '.db3') or (path.is_dir() and (path / 'metadata.yaml').exists())


def load_ground_truth(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """GT (stamps, poses) from a TUM file, a bag's /ground_truth/pose, or a dataset folder."""
    path = Path(path)
    if is_bag(path):
        from ..bags.bag_io import read_ground_truth
        return read_ground_truth(path)
    if path.is_file():
        return read_tum_trajectory(path)
    from ..datasets import open_dataset
    ds = open_dataset(path)
    keep = [i for i, p in enumerate(ds.gt_poses) if p is not None]
    return np.array(ds.stamps)[keep], np.array([ds.gt_poses[i] for i in keep]).reshape(-1, 4, 4)


def load_intrinsics(path: str | Path):
    """The camera intrinsics of a bag or a dataset folder (None for a bare trajectory file)."""
    path = Path(path)
    if is_bag(path):
        from ..bags.bag_io import read_intrinsics
        return read_intrinsics(path)
    if path.is_file():
        return None
    from ..datasets import open_dataset
    return open_dataset(path).intrinsics


def image_pairs(renders: Path, references: Path) -> list[tuple[Path, Path]]:
    refs = {p.stem: p for p in references.iterdir() if p.suffix.lower() in ('.png', '.jpg')}
    return [(p, refs[p.stem]) for p in sorted(renders.iterdir()) if p.stem in refs]


def evaluate(args) -> dict:
    report: dict = {}
    if args.traj:
        est_s, est_p = read_tum_trajectory(args.traj)
        gt_s, gt_p = load_ground_truth(args.gt)
        tr = evaluate_trajectory(est_s, est_p, gt_s, gt_p, max_dt=args.max_dt)
        report.update(tr.to_dict())
        if args.plot:
            plot_trajectory_top_down(tr, args.plot)
    gt_mesh_path = args.gt_mesh
    if args.mesh and not gt_mesh_path and args.gt and is_bag(Path(args.gt)):
        candidate = Path(args.gt) / 'gt_mesh.ply' if Path(args.gt).is_dir() else None
        gt_mesh_path = candidate if candidate and candidate.exists() else None
    if args.mesh:
        if not gt_mesh_path:
            raise SystemExit('--mesh needs --gt-mesh (or a bag folder with gt_mesh.ply as --gt)')
        est = o3d.io.read_triangle_mesh(str(args.mesh))
        gt = o3d.io.read_triangle_mesh(str(gt_mesh_path))
        if args.align_mesh:           # a SLAM mesh lives in the estimate's frame: move it as the ATE aligns
            if not args.traj:
                raise SystemExit('--align-mesh needs --traj and --gt')
            est.transform(tr.alignment)
        report.update(mesh_metrics(est, gt, threshold=args.threshold, n_points=args.mesh_points))
        report['depth_l1_m'] = depth_l1(est, gt, n_views=args.depth_views)
    if args.renders:
        pairs = image_pairs(Path(args.renders), Path(args.references))
        if not pairs:
            raise SystemExit(f'no render/reference images with matching names in {args.renders}, {args.references}')
        ims = [(cv2.imread(str(a))[..., ::-1], cv2.imread(str(b))[..., ::-1]) for a, b in pairs]
        report['psnr_db'] = float(np.mean([psnr(a, b) for a, b in ims]))
        report['ssim'] = float(np.mean([ssim(a, b) for a, b in ims]))
        report['images_compared'] = len(ims)
    return report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='loopy-eval', description=__doc__)
    ap.add_argument('--traj', help='estimated trajectory, TUM format')
    ap.add_argument('--gt', help='ground truth: TUM file, bag (folder or .mcap) or dataset folder')
    ap.add_argument('--max-dt', type=float, default=0.02, help='stamp association tolerance (s)')
    ap.add_argument('--plot', help='write a top-down trajectory plot (PNG)')
    ap.add_argument('--align-mesh', action='store_true',
                    help='transform --mesh by the trajectory alignment first (a mesh in the estimate\'s frame)')
    ap.add_argument('--mesh', help='estimated mesh (PLY)')
    ap.add_argument('--gt-mesh', help='ground-truth mesh (PLY)')
    ap.add_argument('--threshold', type=float, default=0.01, help='precision/recall distance (m)')
    ap.add_argument('--mesh-points', type=int, default=200_000)
    ap.add_argument('--depth-views', type=int, default=100, help='virtual views for depth L1 (paper: 1000)')
    ap.add_argument('--renders', help='folder of rendered frames')
    ap.add_argument('--references', help='folder of input frames with the same file names')
    ap.add_argument('--out', help='JSON report path (default: stdout only)')
    a = ap.parse_args(argv)
    if a.traj and not a.gt:
        ap.error('--traj needs --gt')
    if a.renders and not a.references:
        ap.error('--renders needs --references')
    if not (a.traj or a.mesh or a.renders):
        ap.error('nothing to evaluate: give --traj, --mesh or --renders')
    report = evaluate(a)
    text = json.dumps(report, indent=2)
    if a.out:
        Path(a.out).write_text(text + '\n')
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
