"""Open3D's tensor multi-scale hybrid RGB-D odometry, on image pyramids made here so that it repeats.

``t.pipelines.odometry.rgbd_odometry_multi_scale`` builds its intensity pyramid with Intel IPP's Gaussian
filter, whose float rounding follows the buffers' alignment in memory: two processes given the same frames
part by up to 5e-4 in a pose's entries, and on an ill-conditioned frame that picks another ICP basin
(docs/deviations.md 47). Its per-level step (``compute_odometry_result_hybrid``) is exact on one thread, so
this module runs the same coarse-to-fine loop, with the same early stop, on the same pyramids: Open3D's
grey, then OpenCV's 5x5 Gaussian of sigma 1 and every second pixel (Open3D's PyrDown to 1 ulp) and Sobel,
and a depth pyramid written here (Open3D's PyrDownDepth is not exposed to Python). Each frame's
pyramid is built once and serves as the source, then as the next frame's target.
"""
from __future__ import annotations

import cv2
import numpy as np
import open3d as o3d
import open3d.core as o3c

_ODOMETRY = o3d.t.pipelines.odometry
_GAUSS5 = np.array([1, 4, 6, 4, 1], np.float32) / 16


def pyrdown_depth(depth: np.ndarray, max_diff: float) -> np.ndarray:
    """Half-size depth (NaN = none): at each even pixel, the 5x5 Gaussian mean of the depths within
    ``max_diff`` of it, so that no average spans a depth edge (Open3D's PyrDownDepth, from ICPCUDA)."""
    h, w = depth.shape
    padded = np.pad(depth, 2, constant_values=np.nan)      # outside the image counts as no depth
    centre = depth[0::2, 0::2]
    num, den = np.zeros_like(centre), np.zeros_like(centre)
    for i in range(5):
        for j in range(5):
            v = padded[i:i + h:2, j:j + w:2]
            near = np.abs(v - centre) < max_diff          # False where either is NaN
            num += np.where(near, _GAUSS5[i] * _GAUSS5[j] * v, 0)
            den += np.where(near, _GAUSS5[i] * _GAUSS5[j], 0)
    with np.errstate(invalid='ignore', divide='ignore'):
        return np.where(np.isfinite(centre) & (den > 0), num / den, np.nan).astype(np.float32)


def _sobel(image: np.ndarray, dx: int, dy: int) -> o3c.Tensor:
    return _column(cv2.Sobel(image, cv2.CV_32F, dx, dy, ksize=3, borderType=cv2.BORDER_REPLICATE))


def _column(image: np.ndarray) -> o3c.Tensor:
    return o3c.Tensor(np.ascontiguousarray(image, np.float32)[..., None])


class FramePyramid:
    """One frame's levels, coarse first: depth in metres (NaN beyond ``depth_max`` or missing), intensity in
    [0, 1], their Sobel gradients, the vertex map and the level's intrinsics; and the full-size depth image
    for the information matrix."""

    def __init__(self, rgb_u8: np.ndarray, depth_m: np.ndarray, K: np.ndarray, levels: int, depth_max: float,
                 depth_outlier_trunc: float):
        valid = np.isfinite(depth_m) & (depth_m > 0) & (depth_m < depth_max)
        depth = np.where(valid, depth_m, np.nan).astype(np.float32)
        self.depth_image = o3d.t.geometry.Image(o3c.Tensor(np.where(valid, depth, 0).astype(np.float32)))
        # Open3D's grey (integer, so it repeats): OpenCV's rounds differently by 1/255 on some pixels
        gray = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(rgb_u8))).rgb_to_gray().to(o3c.float32)
        gray = gray.as_tensor().numpy()[..., 0]
        K = K.astype(np.float64).copy()
        self.levels = []
        for level in range(levels):
            depth_t, K_t = _column(depth), o3c.Tensor(K.copy())
            self.levels.append({
                'depth': depth_t, 'intensity': _column(gray), 'K': K_t,
                'intensity_dx': _sobel(gray, 1, 0), 'intensity_dy': _sobel(gray, 0, 1),
                'depth_dx': _sobel(depth, 1, 0), 'depth_dy': _sobel(depth, 0, 1),
                'vertex': o3d.t.geometry.Image(depth_t).create_vertex_map(K_t, float('nan')).as_tensor()})
            if level < levels - 1:
                depth = pyrdown_depth(depth, 2 * depth_outlier_trunc)
                gray = cv2.GaussianBlur(gray, (5, 5), 1.0, borderType=cv2.BORDER_REPLICATE)[0::2, 0::2]
                K[:2] /= 2
        self.levels.reverse()


def hybrid_odometry(source: FramePyramid, target: FramePyramid, init: np.ndarray, criteria,
                    params) -> tuple[np.ndarray, float]:
    """(T_target_source, fitness) by Open3D's hybrid (photometric + geometric) steps, coarse to fine, each
    level stopped early as ``rgbd_odometry_multi_scale`` stops it."""
    T = o3c.Tensor(np.asarray(init, np.float64))
    fitness, rmse = 1.0, 0.0
    for s, t, c in zip(source.levels, target.levels, criteria):
        for _ in range(c.max_iteration):
            step = _ODOMETRY.compute_odometry_result_hybrid(
                s['depth'], t['depth'], s['intensity'], t['intensity'], t['depth_dx'], t['depth_dy'],
                t['intensity_dx'], t['intensity_dy'], s['vertex'], s['K'], T, params.depth_outlier_trunc,
                params.depth_huber_delta, params.intensity_huber_delta)
            T = step.transformation @ T
            if (abs(fitness - step.fitness) / fitness < c.relative_fitness
                    and abs(rmse - step.inlier_rmse) / max(rmse, 1e-300) < c.relative_rmse):
                break
            fitness, rmse = step.fitness, step.inlier_rmse
    return T.numpy(), fitness
