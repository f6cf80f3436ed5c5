"""The frames Loopy's poses live in (REP-103 / REP-105), ROS-free.

``map`` is z-up: the first base pose is the identity (or the pose given on ``initial_pose_topic``). The
tracker's world is ``odom`` (the continuous, uncorrected tracking; every submap's frame is it at the
submap's start) and a loop closure moves ``odom`` in ``map`` by the active submap's correction:

    map -> odom            correction of the active submap (T_map<-submap)
    odom -> base_frame     T_local @ inv(T_base<-camera), T_local = the camera's tracked pose
    base_frame -> camera   the static extrinsic (default: the optical rotation, so base is x forward, z up)
    map -> submap_<id>     that submap's correction
"""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# T_base<-camera for a camera at the base origin looking along base x: optical z = base x, x = -y, y = -z.
OPTICAL_IN_BASE = np.array([[0.0, 0.0, 1.0, 0.0],
                            [-1.0, 0.0, 0.0, 0.0],
                            [0.0, -1.0, 0.0, 0.0],
                            [0.0, 0.0, 0.0, 1.0]])
# the same as a ``base_to_camera`` parameter: x, y, z, qx, qy, qz, qw (static_transform_publisher's order)
DEFAULT_BASE_TO_CAMERA = [0.0, 0.0, 0.0, -0.5, 0.5, -0.5, 0.5]


def extrinsic(values) -> np.ndarray:
    """T_base<-camera from ``[x, y, z, qx, qy, qz, qw]``; ValueError unless 7 finite values with a unit
    quaternion."""
    v = np.asarray(list(values), dtype=float)
    if v.shape != (7,) or not np.isfinite(v).all():
        raise ValueError(f'base_to_camera needs 7 finite values [x, y, z, qx, qy, qz, qw], got {list(values)}')
    n = np.linalg.norm(v[3:])
    if abs(n - 1.0) > 1e-3:
        raise ValueError(f'base_to_camera quaternion {v[3:].tolist()} is not unit length (|q| = {n:.4f})')
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(v[3:] / n).as_matrix()
    T[:3, 3] = v[:3]
    return T


def camera_start_pose(T_base_cam: np.ndarray, T_map_base: np.ndarray | None = None) -> np.ndarray:
    """The first camera pose in ``map``: the base starts at the identity unless a start pose is given."""
    return (np.eye(4) if T_map_base is None else T_map_base) @ T_base_cam


def base_pose(T_cam: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    """The base's pose in the camera pose's frame (odom or map)."""
    return T_cam @ np.linalg.inv(T_base_cam)


def twist(T_prev: np.ndarray, T_cur: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(linear m/s, angular rad/s) of the motion from T_prev to T_cur in T_cur's own axes (nav_msgs/Odometry
    gives the twist in ``child_frame_id``), by finite differences; zero for dt <= 0."""
    if dt <= 0:
        return np.zeros(3), np.zeros(3)
    rel = np.linalg.inv(T_cur) @ T_prev            # where the previous pose is, seen from the current one
    return -rel[:3, 3] / dt, -Rotation.from_matrix(rel[:3, :3]).as_rotvec() / dt


def world_covariance_to_base(cov_world: np.ndarray, T_cam: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    """A camera pose covariance over world-axis increments (rotation about the camera centre, translation),
    ordered [rx, ry, rz, x, y, z], as nav_msgs wants it for the base: [x, y, z, rx, ry, rz] of the base,
    whose position moves with the lever arm r = t_base - t_camera under a rotation."""
    r = (base_pose(T_cam, T_base_cam)[:3, 3] - T_cam[:3, 3])
    skew = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])
    J = np.zeros((6, 6))                 # [dt_base; drot] from [drot; dt_cam]
    J[:3, :3], J[:3, 3:], J[3:, :3] = -skew, np.eye(3), np.eye(3)
    return J @ cov_world @ J.T
