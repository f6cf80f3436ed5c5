"""PSNR and SSIM of rendered vs input frames (scikit-image's SSIM)."""
from __future__ import annotations

import numpy as np
from skimage.metrics import structural_similarity


def psnr(rendered: np.ndarray, reference: np.ndarray, mask: np.ndarray | None = None) -> float:
    a = np.asarray(rendered, np.float64) / 255.0
    b = np.asarray(reference, np.float64) / 255.0
    diff = (a - b) ** 2
    mse = diff[mask].mean() if mask is not None else diff.mean()
    return float('inf') if mse == 0 else float(-10 * np.log10(mse))


def ssim(rendered: np.ndarray, reference: np.ndarray) -> float:
    return float(structural_similarity(np.asarray(rendered), np.asarray(reference), channel_axis=-1,
                                       data_range=255))
