"""Another source's odometry (wheel odometry, a VIO: nav_msgs/Odometry of the base) as the tracker's motion
prior: the camera's motion between two image stamps, time-interpolated and mapped through the base-to-camera
extrinsic. ROS-free; the node feeds it the samples."""
from __future__ import annotations

from bisect import bisect_left
from collections import deque

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


class ExternalOdometry:
    def __init__(self, T_base_cam: np.ndarray, max_gap_s: float = 0.2, keep: int = 4096):
        """``max_gap_s``: the longest span between two samples to interpolate across, and how far past the
        newest sample a stamp may lie (held there); beyond, the odometry is stale and the caller falls back."""
        self.T_bc, self.T_cb = T_base_cam, np.linalg.inv(T_base_cam)
        self.max_gap_ns = int(max_gap_s * 1e9)
        self.stamps: deque = deque(maxlen=keep)
        self.poses: deque = deque(maxlen=keep)

    def add(self, stamp_ns: int, T_odom_base: np.ndarray) -> bool:
        """A sample; False (ignored) when it is not newer than the last one."""
        if self.stamps and stamp_ns <= self.stamps[-1]:
            return False
        self.stamps.append(int(stamp_ns))
        self.poses.append(np.asarray(T_odom_base, float))
        return True

    def newest_ns(self) -> int:
        return self.stamps[-1] if self.stamps else -1

    def pose_at(self, stamp_ns: int) -> np.ndarray | None:
        """The base pose at ``stamp_ns``: interpolated between the samples around it (slerp, lerp), held at the
        newest one up to max_gap past it; None when no sample is close enough."""
        if not self.stamps or stamp_ns < self.stamps[0]:
            return None
        if stamp_ns >= self.stamps[-1]:
            return self.poses[-1].copy() if stamp_ns - self.stamps[-1] <= self.max_gap_ns else None
        i = bisect_left(self.stamps, stamp_ns)
        if self.stamps[i] == stamp_ns:
            return self.poses[i].copy()
        t0, t1 = self.stamps[i - 1], self.stamps[i]          # i >= 1: stamps[0] < stamp_ns < stamps[-1]
        if t1 - t0 > self.max_gap_ns:
            return None
        a, b = self.poses[i - 1], self.poses[i]
        w = (stamp_ns - t0) / (t1 - t0)
        T = np.eye(4)
        T[:3, :3] = Slerp([0.0, 1.0], Rotation.from_matrix([a[:3, :3], b[:3, :3]]))(w).as_matrix()
        T[:3, 3] = (1 - w) * a[:3, 3] + w * b[:3, 3]
        return T

    def camera_motion(self, prev_ns: int, cur_ns: int) -> np.ndarray | None:
        """T_prev<-cur of the camera, or None when either stamp has no odometry close enough (stale)."""
        a, b = self.pose_at(prev_ns), self.pose_at(cur_ns)
        if a is None or b is None:
            return None
        return self.T_cb @ np.linalg.inv(a) @ b @ self.T_bc
