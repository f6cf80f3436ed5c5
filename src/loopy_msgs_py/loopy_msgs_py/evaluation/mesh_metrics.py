"""Reconstruction metrics against a ground-truth mesh (Open3D): accuracy, completion, precision, recall, F1
at a threshold after ICP alignment, and depth L1 over random virtual views."""
from __future__ import annotations

import numpy as np
import open3d as o3d

from ..camera_model import Intrinsics


def sample_surface(mesh: o3d.geometry.TriangleMesh, n: int, seed: int = 0) -> o3d.geometry.PointCloud:
    o3d.utility.random.seed(seed)
    return mesh.sample_points_uniformly(number_of_points=n)


def _as_cloud(geom, n: int, seed: int) -> o3d.geometry.PointCloud:
    if isinstance(geom, o3d.geometry.TriangleMesh):
        if len(geom.triangles) == 0:
            raise ValueError('mesh has no triangles')
        return sample_surface(geom, n, seed)
    return geom


def _distances(pts: o3d.geometry.PointCloud, target, T_pts_to_target: np.ndarray) -> np.ndarray:
    """Distance of each point (moved by T) to ``target``: a mesh's surface, or a cloud's points."""
    if isinstance(target, o3d.geometry.TriangleMesh):
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(target))
        p = np.asarray(pts.points) @ T_pts_to_target[:3, :3].T + T_pts_to_target[:3, 3]
        return scene.compute_distance(o3d.core.Tensor(p.astype(np.float32))).numpy()
    return np.asarray(o3d.geometry.PointCloud(pts).transform(T_pts_to_target).compute_point_cloud_distance(
        target))


def mesh_metrics(est, gt, threshold: float = 0.01, n_points: int = 200_000, icp: bool = True,
                 icp_max_dist: float = 0.05) -> dict:
    """Accuracy (est -> gt mean distance), completion (gt -> est), precision/recall/F1 at ``threshold``."""
    est_pc, gt_pc = _as_cloud(est, n_points, seed=1), _as_cloud(gt, n_points, seed=2)
    T = np.eye(4)
    if icp:
        reg = o3d.pipelines.registration.registration_icp(
            est_pc, gt_pc, icp_max_dist, np.eye(4),
            o3d.pipelines.registration.TransformationEstimationPointToPoint(),
            o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=50))
        T = reg.transformation
        est_pc = o3d.geometry.PointCloud(est_pc).transform(T)
    # Distances to the other side's surface where it is a mesh (exact, independent of sampling density),
    # to its points otherwise.
    d_est = _distances(est_pc, gt, np.eye(4))
    d_gt = _distances(gt_pc, est, np.linalg.inv(T))
    precision = float((d_est < threshold).mean())
    recall = float((d_gt < threshold).mean())
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    tag = f'{round(threshold * 100)}cm'
    return {'accuracy_m': float(d_est.mean()), 'completion_m': float(d_gt.mean()),
            f'precision_{tag}': precision, f'recall_{tag}': recall, f'f1_{tag}': f1,
            'icp_alignment': np.asarray(T).tolist()}


def split_long_edges(mesh: o3d.geometry.TriangleMesh, max_edge: float) -> o3d.geometry.TriangleMesh:
    """The same surface in triangles no longer than ``max_edge``, each split at its longest edge's midpoint
    (T-junctions are left: only the surface matters here), so that culling by vertex is fine-grained."""
    v, t = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    while True:
        e = np.stack([np.linalg.norm(v[t[:, (k + 1) % 3]] - v[t[:, k]], axis=1) for k in range(3)], 1)
        longest = e.argmax(1)
        split = e[np.arange(len(t)), longest] > max_edge
        if not split.any():
            break
        ts, k = t[split], longest[split]
        a, b, c = (ts[np.arange(len(ts)), (k + j) % 3] for j in range(3))   # a-b is the longest edge
        m = np.arange(len(v), len(v) + len(ts))
        v = np.vstack([v, 0.5 * (v[a] + v[b])])
        t = np.vstack([t[~split], np.stack([a, m, c], 1), np.stack([m, b, c], 1)])
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t))


def cull_to_views(mesh: o3d.geometry.TriangleMesh, poses: np.ndarray, intr: Intrinsics, max_edge: float = 0.05,
                  tolerance: float = 0.03, depth_max: float = 10.0) -> o3d.geometry.TriangleMesh:
    """The triangles some camera saw, as NICE-SLAM and Point-SLAM cull the GT mesh before scoring: all three
    vertices inside a view's image, in front of it, and not behind the surface its rays hit first (the mesh's
    own ray cast at that view, plus ``tolerance``)."""
    fine = split_long_edges(mesh, max_edge)
    v, t = np.asarray(fine.vertices), np.asarray(fine.triangles)
    scene = o3d.t.geometry.RaycastingScene()                 # the same surface, in its few original triangles
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    seen = np.zeros(len(v), bool)
    for T in poses:
        depth = render_depth(scene, T, intr)
        pc = (v - T[:3, 3]) @ T[:3, :3]
        z = pc[:, 2]
        u, r, inside = intr.pixels(pc)
        inside &= z < depth_max
        d = depth[r[inside], u[inside]]
        seen[np.flatnonzero(inside)[(d > 0) & (z[inside] <= d + tolerance)]] = True
    keep = seen[t].all(1)
    out = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t[keep]))
    out.remove_unreferenced_vertices()
    return out


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    from ..synthetic.trajectory import look_rotation
    fwd = target - eye
    up = np.array([0.0, 0.0, 1.0]) if abs(fwd[2]) < 0.95 * np.linalg.norm(fwd) else np.array([0.0, 1.0, 0.0])
    T = np.eye(4)
    T[:3, :3] = look_rotation(fwd, up)
    T[:3, 3] = eye
    return T


def render_depth(scene: o3d.t.geometry.RaycastingScene, T_wc: np.ndarray, intr: Intrinsics) -> np.ndarray:
    d = intr.pixel_rays().reshape(-1, 3) @ T_wc[:3, :3].T
    o = np.broadcast_to(T_wc[:3, 3], d.shape)
    t = scene.cast_rays(o3d.core.Tensor(np.hstack([o, d]).astype(np.float32)))['t_hit'].numpy()
    return np.where(np.isfinite(t), t, 0.0).reshape(intr.height, intr.width)


def depth_l1(est_mesh: o3d.geometry.TriangleMesh, gt_mesh: o3d.geometry.TriangleMesh, n_views: int = 100,
             seed: int = 0, intr: Intrinsics = Intrinsics(160, 120, 80.0, 80.0, 79.5, 59.5)) -> float:
    """Mean |D_gt - D_est| over pixels where the GT mesh is hit, from random views inside the GT bounds.

    As in NICE-SLAM's evaluation, views sit at random points in the GT mesh's bounding box looking at
    random surface points; a pixel the estimated mesh misses counts with depth 0.
    """
    rng = np.random.default_rng(seed)
    scenes = []
    for m in (gt_mesh, est_mesh):
        s = o3d.t.geometry.RaycastingScene()
        s.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
        scenes.append(s)
    lo, hi = gt_mesh.get_min_bound(), gt_mesh.get_max_bound()
    margin = 0.15 * (hi - lo)
    targets = np.asarray(sample_surface(gt_mesh, 10_000, seed).points)
    errs = []
    while len(errs) < n_views:
        eye = rng.uniform(lo + margin, hi - margin)
        tgt = targets[rng.integers(len(targets))]
        if np.linalg.norm(tgt - eye) < 0.3:
            continue
        T = _look_at(eye, tgt)
        d_gt = render_depth(scenes[0], T, intr)
        valid = d_gt > 0
        if valid.mean() < 0.5:
            continue
        d_est = render_depth(scenes[1], T, intr)
        errs.append(np.abs(d_gt[valid] - d_est[valid]).mean())
    return float(np.mean(errs))
