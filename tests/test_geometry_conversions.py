import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CameraInfo, PointCloud2, PointField

from loopy_msgs_py.camera_model import Intrinsics
from loopy_msgs_py.conversions import ConversionError
from loopy_msgs_py.conversions import camera_info as ci
from loopy_msgs_py.conversions import pointcloud as pc
from loopy_msgs_py.conversions import pose as ps
from loopy_msgs_py.conversions import tracked_frame as tf
from loopy_msgs_py.mapping_schedule import FrameSchedule


def random_pose(seed):
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    return T


def test_camera_info_round_trip():
    intr = Intrinsics(320, 240, 262.1, 263.4, 159.5, 119.5, (0.1, -0.2, 0.001, 0.002, 0.05))
    msg = ci.intrinsics_to_camera_info(intr, frame_id='camera_color_optical_frame')
    assert msg.p[0] == intr.fx and msg.p[3] == 0.0
    assert ci.camera_info_to_intrinsics(msg) == intr


def test_camera_info_malformed_rejected():
    with pytest.raises(ConversionError, match='empty size'):
        ci.camera_info_to_intrinsics(CameraInfo())
    msg = ci.intrinsics_to_camera_info(Intrinsics(4, 4, 2.0, 2.0, 1.5, 1.5))
    msg.k = [0.0] * 9
    with pytest.raises(ConversionError, match='pinhole'):
        ci.camera_info_to_intrinsics(msg)


def test_pose_stamped_and_odometry_round_trip():
    T = random_pose(1)
    stamp = ps.sec_to_stamp(1700000000.123456)
    msg = ps.matrix_to_pose_stamped(T, stamp)
    assert msg.header.frame_id == 'map' and ps.stamp_to_ns(msg.header.stamp) == 1700000000123456000
    np.testing.assert_allclose(ps.pose_stamped_to_matrix(msg), T, atol=1e-12)
    cov = np.diag(np.arange(1.0, 7.0))
    odo = ps.matrix_to_odometry(T, stamp, covariance=cov, linear=[1.0, 2.0, 3.0], angular=[0.1, 0.2, 0.3])
    assert (odo.header.frame_id, odo.child_frame_id) == ('odom', 'base_link')     # REP-105
    np.testing.assert_allclose(ps.odometry_to_matrix(odo), T, atol=1e-12)
    np.testing.assert_allclose(np.reshape(odo.pose.covariance, (6, 6)), cov)
    assert (odo.twist.twist.linear.y, odo.twist.twist.angular.z) == (2.0, 0.3)
    tf = ps.matrix_to_transform(T, stamp, 'map', 'odom')
    assert (tf.header.frame_id, tf.child_frame_id) == ('map', 'odom')
    np.testing.assert_allclose(ps.transform_to_matrix(tf), T, atol=1e-12)


def test_path_round_trip():
    poses = np.array([random_pose(i) for i in range(5)])
    stamps = 100.0 + np.arange(5) / 30
    msg = ps.matrices_to_path(stamps, poses)
    s2, p2 = ps.path_to_matrices(msg)
    np.testing.assert_allclose(s2, stamps, atol=1e-9)
    np.testing.assert_allclose(p2, poses, atol=1e-12)


def test_optical_to_opengl_flips_y_and_z():
    T = random_pose(3)
    T_gl = T @ ps.OPTICAL_TO_OPENGL
    np.testing.assert_allclose(T_gl[:3, 0], T[:3, 0])
    np.testing.assert_allclose(T_gl[:3, 2], -T[:3, 2])  # OpenGL looks down -z


def test_bad_poses_rejected():
    msg = PoseStamped()
    msg.pose.orientation.w = 0.5
    with pytest.raises(ConversionError, match='quaternion'):
        ps.pose_stamped_to_matrix(msg)
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ConversionError, match='rotation'):
        ps.matrix_to_pose_stamped(bad)
    with pytest.raises(ConversionError):
        ps.matrix_to_pose_stamped(np.eye(3))


def test_pointcloud_multicount_features_round_trip():
    n = 50
    rng = np.random.default_rng(0)
    arr = np.zeros(n, dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('f_geo', '<f4', (32,)),
                             ('f_col', '<f4', (32,)), ('submap', '<u4')])
    for k in ('x', 'y', 'z'):
        arr[k] = rng.normal(size=n)
    arr['f_geo'] = rng.normal(size=(n, 32))
    arr['f_col'] = rng.normal(size=(n, 32))
    arr['submap'] = 7
    msg = pc.structured_to_cloud(arr, frame_id='submap_7')
    geo = [f for f in msg.fields if f.name == 'f_geo'][0]
    assert geo.count == 32 and geo.datatype == PointField.FLOAT32
    assert msg.point_step == 4 * (3 + 64 + 1)
    back = pc.cloud_to_structured(msg)
    for k in arr.dtype.names:
        np.testing.assert_array_equal(back[k], arr[k])


def test_xyz_rgb_round_trip():
    rng = np.random.default_rng(1)
    xyz = rng.normal(size=(20, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, (20, 3)).astype(np.uint8)
    msg = pc.xyz_rgb_to_cloud(xyz, rgb, extra={'weight': rng.random(20).astype(np.float32)})
    assert [f.name for f in msg.fields] == ['x', 'y', 'z', 'rgb', 'weight']
    x2, c2 = pc.cloud_to_xyz_rgb(msg)
    np.testing.assert_array_equal(x2, xyz)
    np.testing.assert_array_equal(c2, rgb)


def test_foreign_cloud_layout_with_padding():
    """A PCL-style cloud (x y z pad rgb, point_step 32) decodes by offsets, not by order."""
    n = 3
    buf = np.zeros(n, dtype={'names': ['x', 'y', 'z', 'rgb'], 'formats': ['<f4'] * 4,
                             'offsets': [0, 4, 8, 16], 'itemsize': 32})
    buf['x'] = [1, 2, 3]
    buf['rgb'] = pc.pack_rgb(np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], np.uint8))
    msg = PointCloud2(height=1, width=n, point_step=32, row_step=32 * n, is_dense=True,
                      fields=[PointField(name='x', offset=0, datatype=7, count=1),
                              PointField(name='y', offset=4, datatype=7, count=1),
                              PointField(name='z', offset=8, datatype=7, count=1),
                              PointField(name='rgb', offset=16, datatype=7, count=1)])
    msg.data = buf.tobytes()
    xyz, rgb = pc.cloud_to_xyz_rgb(msg)
    np.testing.assert_array_equal(xyz[:, 0], [1, 2, 3])
    np.testing.assert_array_equal(rgb, [[255, 0, 0], [0, 255, 0], [0, 0, 255]])


@pytest.mark.parametrize('mutate,match', [
    (lambda m: setattr(m, 'data', bytes(len(m.data) - 4)), 'bytes, expected'),
    (lambda m: setattr(m, 'row_step', 3), 'row_step'),
    (lambda m: m.fields.append(PointField(name='w', offset=10, datatype=7, count=1)), 'exceeds point_step'),
    (lambda m: setattr(m.fields[0], 'datatype', 42), 'unknown PointField datatype'),
    (lambda m: m.fields.append(PointField(name='x', offset=0, datatype=7, count=1)), 'duplicate'),
])
def test_malformed_clouds_rejected(mutate, match):
    msg = pc.xyz_rgb_to_cloud(np.zeros((4, 3), np.float32))
    mutate(msg)
    with pytest.raises(ConversionError, match=match):
        pc.cloud_to_structured(msg)


def test_corrections_follow_the_newest_predecessor_and_round_trip():
    from loopy_msgs_py.corrections import dense_corrections
    T1 = np.eye(4)
    T1[:3, 3] = [0.1, -0.2, 0.3]
    T3 = np.eye(4)
    T3[:3, :3] = Rotation.from_euler('z', 10, degrees=True).as_matrix()
    dense = dense_corrections({1: T1, 3: T3}, 5)
    assert list(dense) == [0, 1, 2, 3, 4, 5]
    np.testing.assert_array_equal(dense[0], np.eye(4))
    for sid, want in ((1, T1), (2, T1), (3, T3), (5, T3)):
        np.testing.assert_array_equal(dense[sid], want)
    back = ps.pose_array_to_corrections(ps.corrections_to_pose_array(dense, 'map', ps.ns_to_stamp(5)))
    assert list(back) == list(dense)
    for sid in dense:
        np.testing.assert_allclose(back[sid], dense[sid], atol=1e-12)
    bad = ps.corrections_to_pose_array(dense, 'map', ps.ns_to_stamp(5))
    bad.poses[2].orientation.w = float('nan')
    with pytest.raises(ConversionError):
        ps.pose_array_to_corrections(bad)


def test_tracked_frame_record_carries_pose_submap_and_schedule():
    rec = tf.TrackedFrameRecord(1_700_000_000_123_456_789, 12, random_pose(3), FrameSchedule(41, False, True, True))
    msg = tf.record_to_msg(rec)
    assert msg.header.frame_id == 'submap_12' and msg.width == 1
    back = tf.msg_to_record(msg)
    assert (back.stamp_ns, back.submap_id, back.schedule) == (rec.stamp_ns, 12, FrameSchedule(41, False, True, True))
    np.testing.assert_allclose(back.T_local, rec.T_local, atol=1e-12)
    assert not back.chain_start
    chain = tf.msg_to_record(tf.record_to_msg(tf.TrackedFrameRecord(5, 3, np.eye(4), FrameSchedule(7, True, True, False),
                                                                     chain_start=True)))
    assert chain.chain_start and chain.schedule.new_submap and chain.link_submap == -1 and chain.link_T is None
    link = random_pose(4)
    linked = tf.msg_to_record(tf.record_to_msg(tf.TrackedFrameRecord(5, 3, np.eye(4), FrameSchedule(7, True, True, False),
                                                                      True, 1, link)))
    assert linked.link_submap == 1
    np.testing.assert_allclose(linked.link_T, link, atol=1e-12)
    older = pc.cloud_to_structured(msg)       # a record written before chain_start and links existed still reads
    older = pc.structured_to_cloud(older[[n for n in older.dtype.names if n in tf._POSE or n in
                                          ('index', 'new_submap', 'mapping', 'keyframe')]], 'submap_12')
    back = tf.msg_to_record(older)
    assert not back.chain_start and back.link_submap == -1 and back.link_T is None
    for frame in ('map', 'submap_x', 'submap_'):
        msg.header.frame_id = frame
        with pytest.raises(ValueError, match='submap_<id>'):
            tf.msg_to_record(msg)
    two = pc.structured_to_cloud(np.concatenate([pc.cloud_to_structured(tf.record_to_msg(rec))] * 2), 'submap_1')
    with pytest.raises(ConversionError, match='expected one record'):
        tf.msg_to_record(two)


@pytest.mark.parametrize('with_colors', [True, False])
def test_mesh_marker_bytes_are_what_rclpy_serializes(with_colors):
    """The mesh Marker written from arrays deserializes to the same Marker as rclpy's serialization of it built
    from Point / ColorRGBA objects (the slow way), with and without vertex colours; odd and even counts (the
    bytes differ only in alignment padding, which rclpy leaves uninitialised)."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import Point
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import ColorRGBA
    from visualization_msgs.msg import Marker

    from loopy_msgs_py.conversions.mesh import mesh_marker_cdr
    rng = np.random.default_rng(3)
    for n_tri in (1, 2, 7):
        v = rng.normal(size=(9, 3))
        f = rng.integers(0, 9, size=(n_tri, 3))
        c = rng.uniform(size=(9, 3)) if with_colors else None
        stamp = Time(sec=12, nanosec=345)
        raw = mesh_marker_cdr(v, f, c, 'map_frame_x', stamp, ns='m')
        ref = Marker()
        ref.header.frame_id, ref.header.stamp, ref.ns = 'map_frame_x', stamp, 'm'
        ref.type, ref.action, ref.pose.orientation.w = Marker.TRIANGLE_LIST, Marker.ADD, 1.0
        ref.scale.x = ref.scale.y = ref.scale.z = 1.0
        ref.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
        ref.points = [Point(x=x, y=y, z=z) for x, y, z in v[f.reshape(-1)].tolist()]
        rgb = c[f.reshape(-1)] if with_colors else np.full((3 * n_tri, 3), 0.7)
        ref.colors = [ColorRGBA(r=r, g=g, b=b, a=1.0) for r, g, b in rgb.astype(np.float32).tolist()]
        back = deserialize_message(raw, Marker)
        assert back == deserialize_message(serialize_message(ref), Marker) and len(raw) == len(serialize_message(ref))
        assert len(back.points) == len(back.colors) == 3 * n_tri and back.header.frame_id == 'map_frame_x'
        np.testing.assert_array_equal([[p.x, p.y, p.z] for p in back.points], v[f.reshape(-1)])
