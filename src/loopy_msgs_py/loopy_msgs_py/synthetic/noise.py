"""Kinect-like depth noise: axial noise growing with z^2, disparity quantisation, holes at depth edges."""
from __future__ import annotations

import cv2
import numpy as np


def kinect_depth_noise(depth: np.ndarray, cos_incidence: np.ndarray, rng: np.random.Generator,
                       dropout: float = 0.002, edge_drop: float = 0.7, grazing_cos: float = 0.12) -> np.ndarray:
    """Noisy copy of a metric depth map (0 = invalid).

    Axial sigma(z) = 1.2 mm + 1.9 mm (z - 0.4)^2 (Nguyen et al. 2012); quantisation step 2.85 mm z^2 (a
    structured-light camera's 1/8-pixel disparity steps, f 580 px, baseline 7.5 cm); pixels at depth edges
    vanish with probability ``edge_drop``, grazing-angle pixels always, others with ``dropout``.
    """
    d = depth.astype(np.float64)
    valid = d > 0
    sigma = 0.0012 + 0.0019 * (d - 0.4) ** 2
    noisy = d + rng.standard_normal(d.shape) * sigma
    step = 0.00285 * d ** 2
    noisy = np.where(valid, np.round(noisy / np.maximum(step, 1e-6)) * step, 0.0)
    dz = np.zeros_like(d)
    dz[:, 1:] = np.maximum(dz[:, 1:], np.abs(np.diff(d, axis=1)))
    dz[1:, :] = np.maximum(dz[1:, :], np.abs(np.diff(d, axis=0)))
    edges = cv2.dilate(((dz > 0.04 * np.maximum(d, 0.1)) & valid).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    drop = (edges & (rng.random(d.shape) < edge_drop)) | (rng.random(d.shape) < dropout) \
        | (cos_incidence < grazing_cos)
    noisy[drop | ~valid] = 0.0
    return noisy.astype(np.float32)
