"""The frame conventions of loopy_msgs_py.frames: a z-up map, REP-105 odometry twist and covariance."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from loopy_msgs_py import frames


def pose(rotvec, t):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def test_the_default_extrinsic_is_the_optical_rotation_so_the_map_is_z_up():
    T_bc = frames.extrinsic(frames.DEFAULT_BASE_TO_CAMERA)
    np.testing.assert_allclose(T_bc, frames.OPTICAL_IN_BASE, atol=1e-12)
    start = frames.camera_start_pose(T_bc)
    # the camera looks along map x; its image "down" (optical y) is map -z
    np.testing.assert_allclose(start[:3, 2], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(start[:3, 1], [0, 0, -1], atol=1e-12)
    np.testing.assert_allclose(frames.base_pose(start, T_bc), np.eye(4), atol=1e-12)
    with pytest.raises(ValueError, match='7 finite'):
        frames.extrinsic([0, 0, 0])
    with pytest.raises(ValueError, match='unit length'):
        frames.extrinsic([0, 0, 0, 0, 0, 0, 2])


def test_twist_is_the_finite_difference_in_the_child_frame():
    a = pose([0, 0, np.pi / 2], [1, 1, 0])            # base facing map +y
    b = a @ pose([0, 0, 0.1], [0.5, 0, 0])            # then 0.5 m forward and 0.1 rad left
    lin, ang = frames.twist(a, b, 0.5)
    # 1 m/s forward in a's axes, seen in b's (turned 0.1 rad further): in the child's axes, not map's
    np.testing.assert_allclose(lin, [np.cos(0.1), -np.sin(0.1), 0], atol=1e-9)
    np.testing.assert_allclose(ang, [0, 0, 0.2], atol=1e-9)
    assert not frames.twist(a, b, 0.0)[0].any()


def test_covariance_moves_to_the_base_with_its_lever_arm():
    T_bc = frames.extrinsic([0.3, 0.0, 0.2] + frames.DEFAULT_BASE_TO_CAMERA[3:])
    T_cam = pose([0.2, -0.1, 0.5], [1.0, 2.0, 0.5])
    rng = np.random.default_rng(0)
    A = rng.normal(size=(6, 6))
    cov = A @ A.T * 1e-4                               # over (rotation, translation) camera increments
    # sample increments, move the camera, read off the base's (translation, rotation) change
    deltas = rng.multivariate_normal(np.zeros(6), cov, size=4000)
    base0 = frames.base_pose(T_cam, T_bc)
    out = []
    for d in deltas:
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(d[:3]).as_matrix() @ T_cam[:3, :3]
        T[:3, 3] = T_cam[:3, 3] + d[3:]
        b = frames.base_pose(T, T_bc)
        out.append(np.r_[b[:3, 3] - base0[:3, 3], Rotation.from_matrix(b[:3, :3] @ base0[:3, :3].T).as_rotvec()])
    empirical = np.cov(np.array(out).T)
    np.testing.assert_allclose(frames.world_covariance_to_base(cov, T_cam, T_bc), empirical, atol=2e-5)


def test_external_odometry_interpolates_and_maps_through_the_extrinsic():
    from loopy_tracker.external_odometry import ExternalOdometry
    T_bc = frames.extrinsic([0.2, 0.0, 0.1] + frames.DEFAULT_BASE_TO_CAMERA[3:])
    ext = ExternalOdometry(T_bc, max_gap_s=0.2)
    base = [pose([0, 0, 0.2 * k], [0.1 * k, 0, 0]) for k in range(4)]      # 10 cm and 0.2 rad per 0.1 s
    for k, T in enumerate(base):
        assert ext.add(k * 100_000_000, T)
    assert not ext.add(0, base[0])                                        # older than the last: ignored
    mid = ext.pose_at(50_000_000)
    np.testing.assert_allclose(mid[:3, 3], [0.05, 0, 0], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_matrix(mid[:3, :3]).as_rotvec(), [0, 0, 0.1], atol=1e-12)
    # the camera moves as the base does, seen through the extrinsic: cam_a -> cam_b
    motion = ext.camera_motion(100_000_000, 300_000_000)
    want = np.linalg.inv(base[1] @ T_bc) @ base[3] @ T_bc
    np.testing.assert_allclose(motion, want, atol=1e-12)
    assert ext.pose_at(400_000_000) is not None                           # held 0.1 s past the newest
    assert ext.camera_motion(100_000_000, 600_000_000) is None            # stale: 0.3 s past it
    assert ext.pose_at(-1) is None
