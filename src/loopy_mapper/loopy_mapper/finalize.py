"""End of capture (paper Sec. 3.2, last part): feature fusion of all submaps into one global neural point
cloud, refinement of its features over the global keyframes with the decoders fixed, and a mesh from
TSDF-fusing rendered depth of the final model along the estimated trajectory, coloured by the colour decoder
at its vertices. Render quality is scored on frames that were never mapped (held back) and on mapped ones.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
import torch

from loopy_msgs_py.camera_model import Intrinsics
from loopy_msgs_py.evaluation.image_metrics import psnr, ssim
from loopy_msgs_py.slam_config import SlamConfig
from loopy_msgs_py.tsdf import TSDFVolume

from .decoders import Decoders
from .frame import prepare_frame
from .mapping import Keyframe, Mapper
from .neural_point_cloud import NeuralPointCloud
from .rendering import colors_at, render_frame
from .submap import Submap


@dataclass
class StoredFrame:
    """A frame kept for the end of capture (raw arrays; prepared on demand)."""
    index: int
    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: Intrinsics
    submap_id: int
    T_local: np.ndarray
    held_back: bool = False     # not mapped: kept to score renders of views the map was not fitted to


def fuse_submaps(submaps: list[Submap]) -> tuple[NeuralPointCloud, dict]:
    """One cloud in ``map``: points linked by the projective initialisation (chains across submaps) are
    averaged in position, geometry and colour feature; the others are copied."""
    if not submaps:
        raise ValueError('no submaps to fuse')
    group_of, n_groups = [], 0
    for s in submaps:
        g = np.full(len(s.cloud), -1, np.int64)
        if len(s.inherited) and s.id > 0:
            g[s.inherited[:, 0]] = group_of[s.id - 1][s.inherited[:, 1]]
        fresh = g < 0
        g[fresh] = np.arange(n_groups, n_groups + fresh.sum())
        n_groups += int(fresh.sum())
        group_of.append(g)
    groups = np.concatenate(group_of)
    pos = np.concatenate([s.points_in_map() for s in submaps]).astype(np.float64)
    f_geo = torch.cat([s.cloud.f_geo for s in submaps]).cpu()
    f_col = torch.cat([s.cloud.f_col for s in submaps]).cpu()
    r_query = np.concatenate([s.cloud.r_query for s in submaps])
    count = np.bincount(groups, minlength=n_groups).astype(np.float64)
    mean_pos = np.stack([np.bincount(groups, pos[:, k], n_groups) for k in range(3)], 1) / count[:, None]
    g = torch.from_numpy(groups)
    cnt = torch.from_numpy(count).float()[:, None]
    mean_geo = torch.zeros(n_groups, f_geo.shape[1]).index_add_(0, g, f_geo) / cnt
    mean_col = torch.zeros(n_groups, f_col.shape[1]).index_add_(0, g, f_col) / cnt
    r = np.full(n_groups, np.inf, np.float32)
    np.minimum.at(r, groups, r_query)
    dev = submaps[0].cloud.device
    fused = NeuralPointCloud(f_geo.shape[1], str(dev))
    fused.add(mean_pos.astype(np.float32), r, mean_geo, mean_col)
    before = len(groups)
    stats = {'points_before_fusion': int(before), 'points_after_fusion': int(n_groups),
             'points_fused_away': int(before - n_groups), 'bytes_before_fusion': int(before * model_point_bytes(fused)),
             'model_bytes': int(n_groups * model_point_bytes(fused))}
    return fused, stats


def model_point_bytes(cloud: NeuralPointCloud) -> int:
    """float32 position (3), r_query (1) and both features per point, as saved and sent."""
    return 4 * (3 + 1 + 2 * cloud.feature_dim)


REFINE_POOL_MAX_RAYS = 400_000   # about 0.5 GB of neighbour tables; long runs share it among their keyframes


def refine(cloud: NeuralPointCloud, decoders: Decoders, cfg: SlamConfig, keyframes: list[tuple], iters: int,
           rng: np.random.Generator) -> float:
    """The paper's final refinement: geometry and colour features over all global keyframes, decoders fixed.
    Its ray pool covers each keyframe densely (``refine_rays_per_view``): a pool of a mapping step's size
    spread over every keyframe let the features fit a few hundred rays per view and blur between them
    (docs/deviations.md 28)."""
    mapper = Mapper(cfg, decoders, cloud)
    mapper.rng = rng
    window = [Keyframe(prepare_frame(f.rgb, f.depth, f.intrinsics, cfg.points, cfg.device), T, f.index)
              for f, T in keyframes]
    per_view = max(1, min(cfg.mapping.refine_rays_per_view, REFINE_POOL_MAX_RAYS // max(len(window), 1)))
    with torch.enable_grad():
        return mapper.optimize(window, iters, fixed_decoders=True, rays_per_frame=per_view)


def render_views(cloud: NeuralPointCloud, decoders: Decoders, cfg: SlamConfig, views: list[tuple],
                 with_color: bool = True):
    """(depth, colour or None, valid) of the model at each (frame, T_map) view; samples centre on the frame's
    depth as in Point-SLAM (the nearest observed depth where it has none)."""
    out = []
    for f, T in views:
        pf = prepare_frame(f.rgb, f.depth, f.intrinsics, cfg.points, cfg.device)
        out.append(render_frame(cloud, decoders, pf, T, cfg.render, with_color=with_color))
    return out


def image_quality(renders, views, suffix: str = '') -> dict:
    """Mean PSNR / SSIM of the rendered colour (``psnr_db_observed``: PSNR over the pixels with observed
    depth, the ones a depth-guided render can place), and the mean |rendered - observed| depth over pixels
    where both exist (``render_depth_l1_m``: the model's own depth, unlike the mesh-based ``depth_l1_m``)."""
    if not views:
        return {}
    p = [psnr(c, f.rgb) for (_, c, _), (f, _) in zip(renders, views)]
    p_obs = [psnr(c, f.rgb, f.depth > 0) for (_, c, _), (f, _) in zip(renders, views) if (f.depth > 0).any()]
    s = [ssim(c, f.rgb) for (_, c, _), (f, _) in zip(renders, views)]
    d = [float(np.abs(r - f.depth)[v & (f.depth > 0)].mean()) for (r, _, v), (f, _) in zip(renders, views)
         if (v & (f.depth > 0)).any()]
    return {'psnr_db' + suffix: float(np.mean(p)), 'psnr_db_observed' + suffix: float(np.mean(p_obs)) if p_obs
            else float('nan'), 'ssim' + suffix: float(np.mean(s)),
            'render_depth_l1_m' + suffix: float(np.mean(d)) if d else float('nan')}


def mesh_from_depth(renders, views, voxel: float, truncation_voxels: float = 4.0) -> o3d.geometry.TriangleMesh:
    """TSDF fusion of rendered depth, marching cubes; rays without neighbours are left out. The vertices are
    coloured afterwards by ``color_vertices``."""
    volume = TSDFVolume(voxel, truncation_voxels * voxel, block_count=8000)
    for (depth, _, valid), (f, T) in zip(renders, views):
        volume.integrate(np.where(valid & (depth > 0), depth, 0), f.intrinsics, T)
    return volume.mesh()


def color_vertices(mesh: o3d.geometry.TriangleMesh, cloud: NeuralPointCloud, decoders: Decoders) -> None:
    """The colour decoder at each vertex (one sample per vertex instead of five per pixel of every view)."""
    v = np.asarray(mesh.vertices, np.float32)
    if len(v):
        rgb = colors_at(cloud, decoders, v)
        mesh.vertex_colors = o3d.utility.Vector3dVector(rgb.astype(np.float64) / 255.0)
