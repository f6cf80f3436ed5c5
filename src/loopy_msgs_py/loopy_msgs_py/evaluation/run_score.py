"""Scores a finished run's folder against its source's ground truth: the metrics.json keys that
``loopy-slam run`` and ``loopy-offline`` share. It runs after the SLAM, never inside it."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .cli import load_ground_truth, load_intrinsics
from .trajectory_metrics import evaluate_trajectory, read_tum_trajectory

TRAJECTORY_KEYS = ('ate_rmse_m', 'sim3_scale', 'ate_rmse_sim3_m', 'rpe_trans_rmse_m', 'rpe_rot_rmse_deg')
MESH_KEYS = ('f1_1cm', 'precision_1cm', 'recall_1cm', 'accuracy_m', 'completion_m')
CULL_VIEWS = 100    # GT poses, evenly over the sequence, that decide which GT surfaces were seen
FINALIZE_KEYS = ('points_before_fusion', 'points_after_fusion', 'model_bytes', 'psnr_db', 'psnr_db_observed', 'ssim',
                 'render_depth_l1_m', 'psnr_db_mapped', 'psnr_db_observed_mapped', 'ssim_mapped',
                 'render_depth_l1_m_mapped', 'psnr_db_before_refinement', 'ssim_before_refinement',
                 'held_back_views', 'finalize_s', 'fusion_s', 'refine_s', 'quality_s', 'mesh_s')


def finalize_metrics(stats: dict) -> dict:
    """The end-of-capture figures that metrics.json keeps (the mapper's own, not scored against GT)."""
    return {k: stats[k] for k in FINALIZE_KEYS if k in stats}


def ground_truth_mesh(source: Path) -> Path | None:
    """gt_mesh.ply in a bag or dataset folder, or beside a single .mcap or a TUM ground-truth file."""
    candidate = source / 'gt_mesh.ply' if source.is_dir() else source.with_name('gt_mesh.ply')
    return candidate if candidate.exists() else None


def score_run(out: Path, source: Path) -> dict:
    """ATE/RPE of out/trajectory.txt and, when out/mesh.ply and a GT mesh exist, the mesh against it (moved by
    the trajectory's alignment: the map frame starts at the first camera). Empty when the source has no GT."""
    source = Path(source)
    traj = out / 'trajectory.txt'
    if not traj.exists():
        return {}
    try:
        gt = load_ground_truth(source)
    except (FileNotFoundError, ValueError, KeyError):
        return {}
    est = read_tum_trajectory(traj)
    if len(gt[0]) < 3 or len(est[0]) < 3:
        return {}
    tr = evaluate_trajectory(*est, *gt)
    scores = {k: tr.to_dict()[k] for k in TRAJECTORY_KEYS}
    gt_mesh = ground_truth_mesh(source)
    if (out / 'mesh.ply').exists() and gt_mesh is not None:
        import open3d as o3d
        from .mesh_metrics import depth_l1, mesh_metrics
        mesh, ref = o3d.io.read_triangle_mesh(str(out / 'mesh.ply')), o3d.io.read_triangle_mesh(str(gt_mesh))
        mesh.transform(tr.alignment)
        mm = mesh_metrics(mesh, ref, threshold=0.01)
        scores.update({k: mm[k] for k in MESH_KEYS})
        scores['depth_l1_m'] = depth_l1(mesh, ref)
        intr = load_intrinsics(source)
        if intr is not None:
            from .mesh_metrics import cull_to_views
            poses = gt[1][np.linspace(0, len(gt[1]) - 1, min(CULL_VIEWS, len(gt[1]))).round().astype(int)]
            mc = mesh_metrics(mesh, cull_to_views(ref, poses, intr), threshold=0.01)
            scores.update({k + '_culled': mc[k] for k in MESH_KEYS})
    return scores
