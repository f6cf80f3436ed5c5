"""Relocalization after tracking loss: a frame is registered against the keyframes tracked before, by ORB
matches and PnP RANSAC (OpenCV), checked against its own depth, then refined by Open3D's RGB-D odometry
against the keyframe's image (the motion prior's method).

Why ORB + PnP and not the loop closer's FPFH + RANSAC + ICP: on the bundled bag a single frame registered
that way against a submap lands 0.46 to 6.3 m off, with fitness up to 0.74 on wrong matches, at 2 to 7 s a
call; ORB + PnP against the right keyframe gives about 50 inliers (10 cm off before refinement), against a
wrong one at most 8. Matching is brute force over every keyframe (no vocabulary): it runs only while lost,
and a few hundred keyframes cost about a millisecond each. PnP alone lands 2 to 19 cm / 0.4 to 4.5 deg off
on the bag's last frames against frame 0 (the matches reproject within 1.2 px at the true pose, but the
poster walls leave translation and rotation confounded); the RGB-D odometry from it lands 0.3 to 1.6 mm /
0.01 to 0.06 deg off, in about 0.2 s. A keyframe keeps its grey image and its depth in mm (230 kB at QVGA);
beyond MAX_KEYFRAMES every other one is dropped, so the database thins out instead of growing.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d

from loopy_msgs_py.camera_model import Intrinsics
from loopy_msgs_py.rotation import rotation_angle_deg
from loopy_msgs_py.tsdf import depth_mm

from .motion_prior import legacy_odometry, legacy_rgbd

ORB_FEATURES = 1000
RATIO = 0.8                     # Lowe's ratio test on the two nearest descriptors
REPROJECTION_PX = 3.0           # PnP RANSAC inlier threshold at QVGA
CANDIDATES = 3                  # keyframes with the most matches that PnP is tried on
DEPTH_AGREEMENT_M = 0.05        # the inliers' predicted depth must agree with the frame's own (median)
ODOMETRY_MIN_FITNESS = 0.3      # correspondences per pixel with depth, as the motion prior's odometry needs
ODOMETRY_ITERATIONS = (20, 10, 5)   # per pyramid level, the motion prior's
REFINED_WITHIN_M, REFINED_WITHIN_DEG = 0.3, 15.0    # the refinement must stay near the PnP pose it starts from
MAX_KEYFRAMES = 600


@dataclass
class Keyframe:
    index: int                  # the tracked frame's index
    chain: int                  # the submap chain it was tracked in
    descriptors: np.ndarray     # N x 32 uint8, ORB, only keypoints with depth
    points: np.ndarray          # N x 3, in the keyframe camera's frame
    grey: np.ndarray            # H x W uint8
    depth_mm: np.ndarray        # H x W uint16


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


def _rgbd(grey: np.ndarray, depth_m: np.ndarray, depth_max: float) -> o3d.geometry.RGBDImage:
    """The motion prior's RGBD image from a grey image (the same weights as OpenCV's RGB to grey)."""
    return legacy_rgbd(np.repeat(grey[..., None], 3, axis=2), depth_m, depth_max)


class KeyframeDatabase:
    def __init__(self, min_inliers: int = 30, depth_max: float = 6.0, depth_min: float = 0.1):
        self.min_inliers, self.depth_max, self.depth_min = min_inliers, depth_max, depth_min
        self.orb = cv2.ORB_create(ORB_FEATURES)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.keyframes: list[Keyframe] = []
        self.odometry_option = o3d.pipelines.odometry.OdometryOption(
            iteration_number_per_pyramid_level=o3d.utility.IntVector(list(ODOMETRY_ITERATIONS)), depth_min=depth_min,
            depth_max=depth_max)

    def _features(self, grey: np.ndarray):
        kps, desc = self.orb.detectAndCompute(grey, None)
        if desc is None:
            return np.zeros((0, 2)), np.zeros((0, 32), np.uint8)
        return np.array([k.pt for k in kps], np.float64), desc

    def add(self, index: int, rgb_u8: np.ndarray, depth_m: np.ndarray, intr: Intrinsics, chain: int = 0) -> None:
        grey = _grey(rgb_u8)
        uv, desc = self._features(grey)
        z = _depth_at(depth_m, uv)
        ok = (z > self.depth_min) & (z < self.depth_max)
        if ok.sum() < self.min_inliers:
            return
        uv, z = uv[ok], z[ok]
        pts = np.stack([(uv[:, 0] - intr.cx) / intr.fx * z, (uv[:, 1] - intr.cy) / intr.fy * z, z], 1)
        self.keyframes.append(Keyframe(index, chain, desc[ok], pts, grey, depth_mm(depth_m)))
        if len(self.keyframes) > MAX_KEYFRAMES:
            self.keyframes = self.keyframes[::2]

    def query(self, rgb_u8: np.ndarray, depth_m: np.ndarray, intr: Intrinsics,
              other_than_chain: int | None = None) -> Relocalization | None:
        """The frame's pose against the keyframe that best explains it (of a chain other than
        ``other_than_chain`` when given), or None when none does."""
        keyframes = [kf for kf in self.keyframes if kf.chain != other_than_chain]
        grey = _grey(rgb_u8)
        uv, desc = self._features(grey)
        if len(desc) < self.min_inliers or not keyframes:
            return None
        scored = []
        for kf in keyframes:
            pairs = self.matcher.knnMatch(desc, kf.descriptors, k=2)
            good = [(m.queryIdx, m.trainIdx) for m, *rest in (p for p in pairs if p)
                    if not rest or m.distance < RATIO * rest[0].distance]
            if len(good) >= self.min_inliers:
                scored.append((len(good), kf, np.array(good)))
        scored.sort(key=lambda s: -s[0])
        best, best_kf = None, None
        for _, kf, good in scored[:CANDIDATES]:
            r = self._pnp(kf, uv[good[:, 0]], kf.points[good[:, 1]], depth_m, intr)
            if r is not None and (best is None or r.inliers > best.inliers):
                best, best_kf = r, kf
        return None if best is None else self._refine(best, best_kf, grey, depth_m, intr)

    def _refine(self, r: Relocalization, kf: Keyframe, grey: np.ndarray, depth_m: np.ndarray,
                intr: Intrinsics) -> Relocalization | None:
        """The PnP pose refined by the hybrid RGB-D odometry against the keyframe's image; None when the
        odometry fails, finds too few correspondences, or leaves the PnP pose far behind (two methods that
        disagree)."""
        K = o3d.camera.PinholeCameraIntrinsic(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
        cur, ref = _rgbd(grey, depth_m, self.depth_max), _rgbd(kf.grey, kf.depth_mm / 1000.0, self.depth_max)
        res = legacy_odometry(cur, ref, K, r.T_kf_cur, self.odometry_option, ODOMETRY_MIN_FITNESS)
        if res is None:
            return None
        T = res[0]
        D = np.linalg.inv(r.T_kf_cur) @ T
        if np.linalg.norm(D[:3, 3]) > REFINED_WITHIN_M or rotation_angle_deg(D[:3, :3]) > REFINED_WITHIN_DEG:
            return None
        return Relocalization(r.index, T, r.inliers)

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
