"""A camera frame prepared for rendering losses: tensors, per-pixel rays, gradients, point radii."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from loopy_msgs_py.camera_model import Intrinsics
from loopy_msgs_py.slam_config import PointCloudConfig


def gradient_magnitude(rgb_u8: np.ndarray) -> np.ndarray:
    """Sobel magnitude of the grey image in [0, 1] units (3x3 kernel, normalised by its weight 8)."""
    grey = cv2.cvtColor(rgb_u8, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    return np.hypot(gx, gy)


def r_add_from_gradient(grad: np.ndarray, cfg: PointCloudConfig) -> np.ndarray:
    """Point-SLAM's dynamic resolution: dense points at colour edges, sparse on flat colour."""
    if not cfg.dynamic_resolution:
        return np.full_like(grad, cfg.r_add_fixed)
    t = np.clip((grad - cfg.grad_low) / (cfg.grad_high - cfg.grad_low), 0.0, 1.0)
    return (cfg.r_add_max + t * (cfg.r_add_min - cfg.r_add_max)).astype(np.float32)


@dataclass
class PreparedFrame:
    rgb: torch.Tensor            # (H*W, 3) float in [0, 1]
    depth: torch.Tensor          # (H*W,) metres, 0 = invalid
    dirs_cam: torch.Tensor       # (H*W, 3) camera-frame ray directions with z = 1
    grad: np.ndarray             # (H*W,) Sobel magnitude
    r_add: np.ndarray            # (H*W,) metres
    intrinsics: Intrinsics
    rgb_u8: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        return self.depth.cpu().numpy() > 0


def prepare_frame(rgb_u8: np.ndarray, depth_m: np.ndarray, intr: Intrinsics, cfg: PointCloudConfig,
                  device: str = 'cpu') -> PreparedFrame:
    h, w = depth_m.shape
    if rgb_u8.shape[:2] != (h, w) or (intr.width, intr.height) != (w, h):
        raise ValueError(f'colour {rgb_u8.shape[:2]}, depth {(h, w)} and intrinsics '
                         f'{(intr.height, intr.width)} sizes differ')
    dirs = intr.pixel_rays(np.float32).reshape(-1, 3)
    depth = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0).astype(np.float32)
    grad = gradient_magnitude(rgb_u8).reshape(-1)
    dev = torch.device(device)
    return PreparedFrame(torch.from_numpy(rgb_u8.reshape(-1, 3).astype(np.float32) / 255.0).to(dev),
                         torch.from_numpy(depth.reshape(-1)).to(dev), torch.from_numpy(dirs).to(dev), grad,
                         r_add_from_gradient(grad, cfg), intr, rgb_u8)


def sample_pixels(frame: PreparedFrame, n: int, rng: np.random.Generator, mode: str = 'uniform',
                  pool: int = 75000) -> np.ndarray:
    """Flat indices of pixels with valid depth: uniform, or uniform among the ``pool`` highest-gradient ones."""
    cand = np.flatnonzero(frame.valid)
    if mode == 'gradient' and len(cand) > pool:
        cand = cand[np.argpartition(-frame.grad[cand], pool)[:pool]]
    elif mode not in ('uniform', 'gradient'):
        raise ValueError(f"pixel sampling must be 'uniform' or 'gradient', got {mode!r}")
    if len(cand) <= n:
        return cand
    return rng.choice(cand, size=n, replace=False)
