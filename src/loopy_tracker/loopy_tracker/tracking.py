"""Frame-to-model tracking (Eq. 3): the camera pose that re-renders the observed depth and colour.

The pose is a quaternion and a translation (camera-to-world), optimised with Adam from an initial guess
(motion_prior); the loss is sum |D - D^| / sqrt(S^_D) + lambda_t |I - I^| over a fixed set of pixels, with pixels
whose depth residual is far above the median masked as outliers; the lowest-loss pose is kept.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from loopy_mapper.config import SlamConfig
from loopy_mapper.decoders import Decoders
from loopy_mapper.frame import PreparedFrame, sample_pixels
from loopy_mapper.neural_point_cloud import NeuralPointCloud
from loopy_mapper.rendering import render_rays


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(x, y, z, w) -> 3x3, differentiable; q need not be normalised."""
    x, y, z, w = q / q.norm()
    return torch.stack([
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)]),
        torch.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)]),
        torch.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)])])


@dataclass
class TrackingResult:
    T_wc: np.ndarray
    loss: float
    iterations: int
    valid_rays: int


class FrameTracker:
    def __init__(self, cfg: SlamConfig):
        self.cfg = cfg
        self.rng = np.random.default_rng(cfg.seed + 1)

    def track(self, cloud: NeuralPointCloud, decoders: Decoders, frame: PreparedFrame, init_T_wc: np.ndarray,
              iters: int | None = None) -> TrackingResult:
        tc, rc, pc = self.cfg.tracking, self.cfg.render, self.cfg.points
        iters = tc.iters if iters is None else iters
        dev = frame.depth.device
        pix = sample_pixels(frame, tc.pixels, self.rng, tc.pixel_sampling, tc.gradient_pool)
        idx = torch.as_tensor(pix, device=dev)
        d_obs, c_obs, dirs_cam = frame.depth[idx], frame.rgb[idx], frame.dirs_cam[idx]
        r_query = 2 * frame.r_add[pix]
        q = torch.tensor(Rotation.from_matrix(init_T_wc[:3, :3]).as_quat(), dtype=torch.float32, device=dev,
                         requires_grad=True)
        t = torch.tensor(init_T_wc[:3, 3], dtype=torch.float32, device=dev, requires_grad=True)
        opt = torch.optim.Adam([{'params': [q], 'lr': tc.lr_rot}, {'params': [t], 'lr': tc.lr_trans}])
        best = (float('inf'), init_T_wc.copy(), 0)
        for it in range(max(iters, 1)):
            R = quat_to_matrix(q)
            res = render_rays(cloud, decoders, t.expand(len(pix), 3), dirs_cam @ R.T, d_obs, r_query, rc,
                              pc.knn, pc.min_neighbors)
            depth_err = (res.depth - d_obs).abs()
            valid = res.valid
            if valid.sum() < 10:
                break
            med = depth_err[valid].median().detach()
            valid = valid & (depth_err < tc.outlier_factor * med.clamp(min=1e-3))
            sigma = torch.sqrt(res.variance.detach() + tc.variance_floor) if tc.normalize_depth else 1.0
            per_ray = depth_err / sigma + tc.lambda_t * (res.color - c_obs).abs().sum(-1)
            loss = per_ray[valid].mean()
            value = float(loss.detach())
            if value < best[0]:
                T = np.eye(4)
                T[:3, :3] = R.detach().cpu().numpy()
                T[:3, 3] = t.detach().cpu().numpy()
                best = (value, T, int(valid.sum()))
            if it == iters - 1:
                break
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        return TrackingResult(best[1], best[0], iters, best[2])
