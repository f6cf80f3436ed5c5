"""PoseStamped / Odometry / Path / TransformStamped <-> 4x4 matrices.

Inside Loopy a pose is a 4x4 camera-to-world matrix T_wc whose camera frame is the REP-103 optical frame
(x right, y down, z forward; the OpenCV convention), world = frame ``map``. These messages carry the pose of
``camera_color_optical_frame`` in ``map``, so the conversion is the identity on axes; code that renders in
the OpenGL convention (x right, y up, z backward) multiplies by ``OPTICAL_TO_OPENGL``.
"""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, TransformStamped
from nav_msgs.msg import Odometry, Path
from scipy.spatial.transform import Rotation

from . import ConversionError

OPTICAL_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])


def _check_matrices(Ts) -> np.ndarray:
    """(N, 4, 4) finite rigid transforms, checked together (a path converts all its poses at once)."""
    T = np.asarray(Ts, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or not np.isfinite(T).all():
        raise ConversionError(f'expected finite 4x4 matrices, got shape {T.shape}')
    R = T[:, :3, :3]
    if len(T) and (np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max() > 1e-4 or (np.linalg.det(R) < 0).any()):
        raise ConversionError('the rotation block is not a proper rotation')
    return T


def _pose(t: np.ndarray, q: np.ndarray) -> Pose:
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in t)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(v) for v in q)
    return pose


def pose_to_matrix(pose: Pose) -> np.ndarray:
    q = np.array([pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w])
    t = np.array([pose.position.x, pose.position.y, pose.position.z])
    n = np.linalg.norm(q)
    if not np.isfinite(t).all():
        raise ConversionError(f'pose has a non-finite position {t.tolist()}')
    if not np.isfinite(q).all() or abs(n - 1.0) > 1e-3:
        raise ConversionError(f'pose has a non-unit or non-finite quaternion (|q| = {n:.6f})')
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q / n).as_matrix()
    T[:3, 3] = t
    return T


def matrix_to_pose(T: np.ndarray) -> Pose:
    T = _check_matrices(np.asarray(T, dtype=np.float64)[None])[0]
    return _pose(T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_quat())


def pose_stamped_to_matrix(msg: PoseStamped) -> np.ndarray:
    return pose_to_matrix(msg.pose)


def matrix_to_pose_stamped(T: np.ndarray, stamp: Time | None = None, frame_id: str = 'map') -> PoseStamped:
    msg = PoseStamped()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.pose = matrix_to_pose(T)
    return msg


def odometry_to_matrix(msg: Odometry) -> np.ndarray:
    return pose_to_matrix(msg.pose.pose)


def matrix_to_odometry(T: np.ndarray, stamp: Time | None = None, frame_id: str = 'odom',
                       child_frame_id: str = 'base_link', covariance: np.ndarray | None = None,
                       linear: np.ndarray | None = None, angular: np.ndarray | None = None) -> Odometry:
    """The pose of ``child_frame_id`` in ``frame_id``; covariance 6x6 over (x, y, z, rx, ry, rz); twist in
    the child's axes."""
    msg = Odometry()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.pose.pose = matrix_to_pose(T)
    if covariance is not None:
        msg.pose.covariance = [float(v) for v in np.asarray(covariance, float).reshape(36)]
    for vec, values in ((msg.twist.twist.linear, linear), (msg.twist.twist.angular, angular)):
        if values is not None:
            vec.x, vec.y, vec.z = (float(v) for v in values)
    return msg


def matrix_to_transform(T: np.ndarray, stamp: Time, parent: str, child: str) -> TransformStamped:
    """T_parent<-child as a TF edge parent -> child."""
    p = matrix_to_pose(T)
    msg = TransformStamped()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp, parent, child
    msg.transform.translation.x, msg.transform.translation.y, msg.transform.translation.z = (
        p.position.x, p.position.y, p.position.z)
    msg.transform.rotation = p.orientation
    return msg


def transform_to_matrix(msg: TransformStamped) -> np.ndarray:
    t, q = msg.transform.translation, msg.transform.rotation
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = t.x, t.y, t.z
    pose.orientation = q
    return pose_to_matrix(pose)


def path_to_matrices(msg: Path) -> tuple[np.ndarray, np.ndarray]:
    """(stamps in seconds (N,), poses (N, 4, 4))."""
    stamps = np.array([stamp_to_sec(p.header.stamp) for p in msg.poses])
    poses = np.array([pose_to_matrix(p.pose) for p in msg.poses]).reshape(-1, 4, 4)
    return stamps, poses


def matrices_to_path(stamps_sec, poses, frame_id: str = 'map', stamp: Time | None = None) -> Path:
    msg = Path()
    msg.header.frame_id = frame_id
    if len(stamps_sec) != len(poses):
        raise ConversionError(f'{len(stamps_sec)} stamps for {len(poses)} poses')
    try:
        P = np.asarray(poses, dtype=np.float64) if len(poses) else np.zeros((0, 4, 4))
    except ValueError as exc:       # ragged input: numpy cannot stack it
        raise ConversionError(f'expected 4x4 matrices: {exc}') from None
    P = _check_matrices(P)
    quats = Rotation.from_matrix(P[:, :3, :3]).as_quat() if len(P) else np.zeros((0, 4))
    msg.poses = []
    for s, T, q in zip(stamps_sec, P, quats):      # one batched conversion, not one per pose per frame
        ps = PoseStamped()
        ps.header.stamp, ps.header.frame_id, ps.pose = sec_to_stamp(s), frame_id, _pose(T[:3, 3], q)
        msg.poses.append(ps)
    if stamp is not None:
        msg.header.stamp = stamp
    elif msg.poses:
        msg.header.stamp = msg.poses[-1].header.stamp
    return msg


def stamp_to_sec(stamp: Time) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def sec_to_stamp(sec: float) -> Time:
    return ns_to_stamp(int(round(float(sec) * 1e9)))


def corrections_to_pose_array(corrections: dict[int, np.ndarray], frame_id: str, stamp: Time) -> PoseArray:
    """Submap corrections with dense ids 0..n-1 (loopy_msgs_py.corrections.dense_corrections)."""
    msg = PoseArray()
    msg.header.stamp, msg.header.frame_id = stamp, frame_id
    msg.poses = [matrix_to_pose(corrections[i]) for i in range(len(corrections))]
    return msg


def pose_array_to_corrections(msg: PoseArray) -> dict[int, np.ndarray]:
    return {i: pose_to_matrix(p) for i, p in enumerate(msg.poses)}
