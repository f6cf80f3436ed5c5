"""Relocalization after tracking loss: a frame is registered against the keyframes tracked before, by ORB
matches and PnP RANSAC (OpenCV), then checked against its own depth.

Why ORB + PnP and not the loop closer's FPFH + RANSAC + ICP: on the bundled bag a single frame registered
that way against a submap lands 0.46 to 6.3 m off, with fitness up to 0.74 on wrong matches, at 2 to 7 s a
call; ORB + PnP against the right keyframe gives about 50 inliers (10 cm off before refinement), against a
wrong one at most 8. Matching is brute force over every keyframe (no vocabulary): it runs only while lost,
and a few hundred keyframes cost about a millisecond each.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from loopy_msgs_py.camera_model import Intrinsics

ORB_FEATURES = 1000
RATIO = 0.8                     # Lowe's ratio test on the two nearest descriptors
REPROJECTION_PX = 3.0           # PnP RANSAC inlier threshold at QVGA
CANDIDATES = 3                  # keyframes with the most matches that PnP is tried on
DEPTH_AGREEMENT_M = 0.05        # the inliers' predicted depth must agree with the frame's own (median)


@dataclass
class Keyframe:
    index: int                  # the tracked frame's index
    descriptors: np.ndarray     # N x 32 uint8, ORB, only keypoints with depth
    points: np.ndarray          # N x 3, in the keyframe camera's frame


@dataclass
class Relocalization:
    index: int                  # the keyframe the frame was registered against
    T_kf_cur: np.ndarray        # the frame's camera in the keyframe camera's frame
    inliers: int


def _grey(rgb_u8: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(np.ascontiguousarray(rgb_u8), cv2.COLOR_RGB2GRAY)


def _depth_at(depth_m: np.ndarray, uv: np.ndarray) -> np.ndarray:
    u = np.clip(np.round(uv[:, 0]).astype(int), 0, depth_m.shape[1] - 1)
    v = np.clip(np.round(uv[:, 1]).astype(int), 0, depth_m.shape[0] - 1)
    z = depth_m[v, u].astype(np.float64)
    return np.where(np.isfinite(z), z, 0.0)


class KeyframeDatabase:
    def __init__(self, min_inliers: int = 30, depth_max: float = 6.0):
        self.min_inliers, self.depth_max = min_inliers, depth_max
        self.orb = cv2.ORB_create(ORB_FEATURES)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.keyframes: list[Keyframe] = []

    def _features(self, rgb_u8: np.ndarray):
        kps, desc = self.orb.detectAndCompute(_grey(rgb_u8), None)
        if desc is None:
            return np.zeros((0, 2)), np.zeros((0, 32), np.uint8)
        return np.array([k.pt for k in kps], np.float64), desc

    def add(self, index: int, rgb_u8: np.ndarray, depth_m: np.ndarray, intr: Intrinsics) -> None:
        uv, desc = self._features(rgb_u8)
        z = _depth_at(depth_m, uv)
        ok = (z > 0.1) & (z < self.depth_max)
        if ok.sum() < self.min_inliers:
            return
        uv, z = uv[ok], z[ok]
        pts = np.stack([(uv[:, 0] - intr.cx) / intr.fx * z, (uv[:, 1] - intr.cy) / intr.fy * z, z], 1)
        self.keyframes.append(Keyframe(index, desc[ok], pts))

    def query(self, rgb_u8: np.ndarray, depth_m: np.ndarray, intr: Intrinsics) -> Relocalization | None:
        """The frame's pose against the keyframe that best explains it, or None when none does."""
        uv, desc = self._features(rgb_u8)
        if len(desc) < self.min_inliers or not self.keyframes:
            return None
        scored = []
        for kf in self.keyframes:
            pairs = self.matcher.knnMatch(desc, kf.descriptors, k=2)
            good = [(m.queryIdx, m.trainIdx) for m, *rest in (p for p in pairs if p)
                    if not rest or m.distance < RATIO * rest[0].distance]
            if len(good) >= self.min_inliers:
                scored.append((len(good), kf, np.array(good)))
        scored.sort(key=lambda s: -s[0])
        best = None
        for _, kf, good in scored[:CANDIDATES]:
            r = self._pnp(kf, uv[good[:, 0]], kf.points[good[:, 1]], depth_m, intr)
            if r is not None and (best is None or r.inliers > best.inliers):
                best = r
        return best

    def _pnp(self, kf: Keyframe, uv: np.ndarray, pts: np.ndarray, depth_m: np.ndarray,
             intr: Intrinsics) -> Relocalization | None:
        ok, rvec, tvec, inl = cv2.solvePnPRansac(pts, uv, intr.K.astype(np.float64), None,
                                                 reprojectionError=REPROJECTION_PX, iterationsCount=300,
                                                 confidence=0.999, flags=cv2.SOLVEPNP_EPNP)
        if not ok or inl is None or len(inl) < self.min_inliers:
            return None
        inl = inl[:, 0]
        # refined on the inliers, then checked against the frame's own depth: a PnP on a repeated texture
        # can fit the image and still put the points at the wrong distance
        rvec, tvec = cv2.solvePnPRefineLM(pts[inl], uv[inl], intr.K.astype(np.float64), None, rvec, tvec)
        R = cv2.Rodrigues(rvec)[0]
        z_pred = (pts[inl] @ R.T + tvec.reshape(1, 3))[:, 2]
        z_seen = _depth_at(depth_m, uv[inl])
        both = z_seen > 0
        if both.sum() < self.min_inliers // 2 or np.median(np.abs(z_pred[both] - z_seen[both])) > DEPTH_AGREEMENT_M:
            return None
        T_cur_kf = np.eye(4)
        T_cur_kf[:3, :3], T_cur_kf[:3, 3] = R, tvec.ravel()
        return Relocalization(kf.index, np.linalg.inv(T_cur_kf), len(inl))
