"""Point-SLAM rendering: samples in a thin band around the observed depth, occupancies and colours from the
decoders on interpolated neighbour features, volume-rendering weights, depth, colour and depth variance."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch
from scipy.ndimage import distance_transform_edt

from loopy_msgs_py.slam_config import RenderConfig

from .decoders import Decoders
from .neural_point_cloud import NeuralPointCloud, search_workers

COLOR_WEIGHT_FLOOR = 1e-4


@dataclass
class RenderResult:
    depth: torch.Tensor       # (R,)
    color: torch.Tensor | None  # (R, 3)
    variance: torch.Tensor    # (R,)
    valid: torch.Tensor       # (R,) bool: at least min_valid_samples samples had neighbours
    weights: torch.Tensor | None = None   # (R, S) volume-rendering weights
    samples: torch.Tensor | None = None   # (R, S, 3) sample positions, a leaf requiring grad (sample_grad)
    surface: torch.Tensor | None = None   # (R,) the occupancy's first 0.5 crossing (nan: none in the band), if asked


def sample_depths(depth_obs: torch.Tensor, cfg: RenderConfig) -> torch.Tensor:
    """(R, S) depths evenly in [band_near, band_far] * d."""
    t = torch.linspace(cfg.band_near, cfg.band_far, cfg.samples, device=depth_obs.device)
    return depth_obs[:, None] * t[None, :]


WEIGHT_SUM_FLOOR = 0.01


def composite(alpha: torch.Tensor, z: torch.Tensor):
    """Volume-rendering weights w_i = alpha_i prod_{j<i} (1 - alpha_j), normalised by their sum over the ray
    (floored at WEIGHT_SUM_FLOOR), with the rendered depth and its variance under them. Unnormalised, a ray
    whose band is not fully occupied renders its depth short by the missing weight times the depth, 2 mm at
    2 m for a sum of 0.999 (docs/deviations.md 29)."""
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[:, :1]), 1.0 - alpha[:, :-1] + 1e-10], 1), 1)
    w = alpha * trans
    w = w / w.sum(1, keepdim=True).clamp(min=WEIGHT_SUM_FLOOR)
    depth = (w * z).sum(1)
    var = (w * (z - depth[:, None]).pow(2)).sum(1)
    return depth, var, w


def surface_depth(alpha: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    """(R,) depth where the occupancy first crosses 0.5 along the band, linear between the two samples around
    it (differentiable in both); nan where the band holds no crossing (all below 0.5, or the first sample
    already above). Unlike the composite, it moves one to one with the surface whatever the sample spacing."""
    above = alpha >= 0.5
    first = above.float().argmax(1)
    ok = above.any(1) & (first >= 1)
    i = first.clamp(min=1)[:, None]
    a0, a1 = alpha.gather(1, i - 1)[:, 0], alpha.gather(1, i)[:, 0]
    z0, z1 = z.gather(1, i - 1)[:, 0], z.gather(1, i)[:, 0]
    d = z0 + (0.5 - a0) / (a1 - a0).clamp(min=1e-6) * (z1 - z0)
    return torch.where(ok, d, torch.full_like(d, float('nan')))


def decode_and_composite(decoders: Decoders, x: torch.Tensor, z: torch.Tensor, f_geo: torch.Tensor,
                         color_features: Callable[[torch.Tensor], torch.Tensor] | None, sample_valid: torch.Tensor,
                         cfg: RenderConfig, surface: bool = False) -> RenderResult:
    """x (R, S, 3), z (R, S), interpolated geometry features (R, S, C), sample_valid (R, S).

    ``color_features(i)`` gives the interpolated colour features of the flat sample indices i. The colour
    decoder runs only on samples whose volume-rendering weight exceeds COLOR_WEIGHT_FLOOR (what is left out
    changes a rendered colour by at most samples * floor); in the thin band nearly every sample passes (99 %
    on the bundled bag), so ``cfg.color_samples`` > 0 keeps only each ray's highest-weight samples and
    renormalises their weights for the colour (docs/deviations.md 38)."""
    r, s = z.shape
    xf = x.reshape(-1, 3)
    raw = decoders.occupancy_logit(xf, f_geo.reshape(r * s, -1)).reshape(r, s)
    alpha = torch.sigmoid(cfg.occupancy_scale * raw) * sample_valid
    depth, var, w = composite(alpha, z)
    color = None
    if color_features is not None:
        wc = w
        if 0 < cfg.color_samples < s:
            top = w.detach().topk(cfg.color_samples, dim=1).indices
            wc = torch.zeros_like(w).scatter(1, top, w.gather(1, top))
            wc = wc / wc.sum(1, keepdim=True).clamp(min=WEIGHT_SUM_FLOOR) * w.sum(1, keepdim=True)
        keep = torch.nonzero(wc.detach().reshape(-1) > COLOR_WEIGHT_FLOOR).squeeze(1)
        rgb = xf.new_zeros(r * s, 3)
        if len(keep):
            rgb = rgb.index_put((keep,), decoders.rgb(xf[keep], color_features(keep)))
        color = (wc[..., None] * rgb.reshape(r, s, 3)).sum(1)
    return RenderResult(depth, color, var, sample_valid.sum(1) >= cfg.min_valid_samples, w,
                        surface=surface_depth(alpha, z) if surface else None)


def render_rays(cloud: NeuralPointCloud, decoders: Decoders, origins: torch.Tensor, dirs: torch.Tensor,
                depth_obs: torch.Tensor, r_query: np.ndarray, cfg: RenderConfig, k: int = 8,
                min_neighbors: int = 2, with_color: bool = True, sample_grad: bool = False,
                surface: bool = False) -> RenderResult:
    """Render rays whose samples may move (tracking): neighbours are searched at the current positions and
    the interpolation stays differentiable in the sample positions (``sample_grad``: with respect to the
    samples themselves, returned as ``samples``, rather than to the origins and directions)."""
    z = sample_depths(depth_obs, cfg)
    x = origins[:, None, :] + z[..., None] * dirs[:, None, :]
    if sample_grad:
        x = x.detach().requires_grad_(True)
    xf = x.reshape(-1, 3)
    nb = cloud.neighbours(xf.detach().cpu().numpy(), np.repeat(r_query, cfg.samples), k)
    f_geo = cloud.interpolate(xf, nb, cloud.f_geo)
    valid = nb.valid(min_neighbors).to(x.device).reshape(z.shape)

    def color_features(keep: torch.Tensor) -> torch.Tensor:
        kc = keep.cpu()
        return cloud.interpolate(xf[keep], nb.rows(kc), cloud.f_col)

    res = decode_and_composite(decoders, x, z, f_geo, color_features if with_color else None, valid.float(), cfg,
                               surface)
    res.samples = x if sample_grad else None
    return res


def band_centres(frame) -> torch.Tensor:
    """The observed depth, with each pixel that has none given its nearest observed pixel's depth (a camera's
    dropouts are mostly single pixels and thin edges on a surface that is seen around them); 1 m where the
    frame has no depth at all."""
    h, w = frame.intrinsics.height, frame.intrinsics.width
    depth = frame.depth.reshape(h, w).cpu().numpy()
    missing = depth <= 0
    if missing.all():
        return torch.ones(h * w, dtype=frame.depth.dtype, device=frame.depth.device)
    if missing.any():
        _, (iy, ix) = distance_transform_edt(missing, return_indices=True)
        depth = depth[iy, ix]
    return torch.from_numpy(np.ascontiguousarray(depth.reshape(-1))).to(frame.depth.device)


def render_frame(cloud: NeuralPointCloud, decoders: Decoders, frame, T_wc: np.ndarray, cfg: RenderConfig,
                 k: int = 8, min_neighbors: int = 2, chunk: int = 20000,
                 with_color: bool = True) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Full-image depth (m), colour (uint8; None without ``with_color``) and ray validity; pixels without
    observed depth centre their band on the nearest observed pixel's depth (``band_centres``)."""
    with torch.no_grad():
        depth_obs = band_centres(frame)
        R = torch.as_tensor(T_wc[:3, :3], dtype=torch.float32, device=depth_obs.device)
        t = torch.as_tensor(T_wc[:3, 3], dtype=torch.float32, device=depth_obs.device)
        dirs = frame.dirs_cam @ R.T
        out_d, out_c, out_v = [], [], []
        for s in range(0, len(depth_obs), chunk):
            sl = slice(s, s + chunk)
            res = render_rays(cloud, decoders, t.expand(dirs[sl].shape[0], 3), dirs[sl], depth_obs[sl],
                              2 * frame.r_add[sl], cfg, k, min_neighbors, with_color=with_color)
            out_d.append(res.depth)
            out_c.append(res.color)
            out_v.append(res.valid)
        h, w = frame.intrinsics.height, frame.intrinsics.width
        depth = torch.cat(out_d).reshape(h, w).cpu().numpy()
        color = (torch.cat(out_c).clamp(0, 1).reshape(h, w, 3).cpu().numpy() * 255 + 0.5).astype(np.uint8) \
            if with_color else None
        return depth, color, torch.cat(out_v).reshape(h, w).cpu().numpy()


def colors_at(cloud: NeuralPointCloud, decoders: Decoders, x: np.ndarray, radius: np.ndarray | None = None,
              chunk: int = 50000) -> np.ndarray:
    """(N, 3) uint8: the colour decoder at positions x (N, 3) from the colour features of their neighbours
    within ``radius`` (default: the query radius of the nearest point); black where none is in reach."""
    if radius is None:
        radius = cloud.r_query[cloud.tree.query(x, k=1, workers=search_workers())[1]] if len(cloud) else \
            np.zeros(len(x), np.float32)
    out = []
    with torch.no_grad():
        for s in range(0, len(x), chunk):
            xs = np.ascontiguousarray(x[s:s + chunk], np.float32)
            nb = cloud.neighbours(xs, radius[s:s + chunk])
            xt = torch.from_numpy(xs).to(cloud.device)
            rgb = decoders.rgb(xt, cloud.interpolate(xt, nb, cloud.f_col)).clamp(0, 1)
            out.append((rgb * (nb.count > 0).to(rgb.device)[:, None]).cpu().numpy())
    rgb = np.concatenate(out) if out else np.zeros((0, 3), np.float32)
    return (rgb * 255 + 0.5).astype(np.uint8)


def point_colors(cloud: NeuralPointCloud, decoders: Decoders) -> np.ndarray:
    """(N, 3) uint8 colour of each point at its own position, for publishing the cloud to other software."""
    return colors_at(cloud, decoders, cloud.positions, cloud.r_query)
