"""The tracker node against bad input and camera-driver formats on real DDS: clear errors in its log,
nothing lost, it keeps going."""
import json
import time

import cv2
import numpy as np
import pytest
import torch

from loopy_msgs_py import topics
from loopy_msgs_py.bags.bag_io import read_bag_frames
from loopy_msgs_py.conversions.camera_info import intrinsics_to_camera_info
from loopy_msgs_py.conversions.image import depth_to_image, numpy_to_compressed, numpy_to_image
from loopy_msgs_py.conversions.pose import matrix_to_pose, ns_to_stamp, pose_stamped_to_matrix, stamp_to_ns
from loopy_msgs_py.evaluation.trajectory_metrics import read_tum_trajectory
from loopy_msgs_py.presets import preset_file
from loopy_msgs_py.slam_config import load_preset
from test_dds_processes import rclpy_node, start, stop  # noqa: F401  (rclpy_node is a fixture)


def stamp_of(k: int) -> int:
    return 1_000_000_000 + k * 33_000_000


class TrackerUnderTest:
    """A tracker_node process and this test's publishers of its colour, depth and camera_info inputs."""

    def __init__(self, node, tmp_path, ros_env, transport='raw', extra=(), preset='cpu'):
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image
        msg_type, suffixes = (Image, ('', '')) if transport == 'raw' else (CompressedImage, ('/compressed',
                                                                                               '/compressedDepth'))
        q = topics.bag_qos()
        self.color = node.create_publisher(msg_type, topics.COLOR_IMAGE + suffixes[0], q)
        self.depth = node.create_publisher(msg_type, topics.DEPTH_IMAGE + suffixes[1], q)
        self.info = node.create_publisher(CameraInfo, topics.COLOR_INFO, q)
        self.poses, self.matrices = [], []

        def on_pose(m):
            self.poses.append(stamp_to_ns(m.header.stamp))
            self.matrices.append(pose_stamped_to_matrix(m))
        node.create_subscription(PoseStamped, topics.POSE, on_pose, q)
        self.log_path = tmp_path / 'tracker.log'
        self.proc = start('tracker_node', '--params-file', str(preset_file(preset)), '-p', 'input_qos:=reliable',
                          '-p', 'lockstep:=true', '-p', 'model_timeout:=0.5', '-p', f'output_dir:={tmp_path}',
                          '-p', f'image_transport:={transport}', *extra, env=ros_env, log=self.log_path)
        writers = (self.color, self.depth, self.info)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and min(w.get_subscription_count() for w in writers) < 1:
            time.sleep(0.1)
        assert min(w.get_subscription_count() for w in writers) >= 1, 'tracker_node never subscribed'

    def send(self, color, depth, stamp_ns):
        color.header.stamp = depth.header.stamp = ns_to_stamp(stamp_ns)
        self.color.publish(color)
        self.depth.publish(depth)
        time.sleep(0.3)

    def wait_for_poses(self, n, timeout=90):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and len(self.poses) < n:
            time.sleep(0.2)
        assert self.proc.poll() is None, 'tracker_node died on its input'
        return stop(self.proc, timeout=60)


def test_tracker_logs_bad_frames_and_tracks_the_good_ones(tmp_path, ros_env, small_bag, rclpy_node):  # noqa: F811
    frames, intr = read_bag_frames(small_bag)
    tr = TrackerUnderTest(rclpy_node, tmp_path, ros_env)

    def send(k, color=None, depth=None, stamp_ns=None):
        tr.send(color if color is not None else numpy_to_image(frames[k].rgb, 'rgb8'),
                depth if depth is not None else depth_to_image(frames[k].depth, '16UC1'),
                stamp_ns if stamp_ns is not None else stamp_of(k))

    send(0)                                                    # before any camera_info: held, not lost
    deadline = time.monotonic() + 30                           # a large first sample may need a resend
    while time.monotonic() < deadline and 'no camera_info' not in tr.log_path.read_text():
        time.sleep(0.1)
    tr.info.publish(intrinsics_to_camera_info(intr))
    time.sleep(0.5)
    bad = numpy_to_image(frames[1].rgb, 'rgb8')
    bad.data = bytes(bad.data)[:100]                           # truncated image
    send(1, color=bad)
    send(2, color=numpy_to_image(frames[2].rgb[..., 0].astype(np.uint16), 'mono16'))   # not a colour encoding
    nan_depth = frames[3].depth.copy()
    nan_depth[:20] = np.nan
    send(3, depth=depth_to_image(nan_depth, '32FC1'))          # 32FC1 with NaN holes: fine
    send(4)
    send(5, stamp_ns=1_000_000_000)                            # older than the last frame
    send(6)
    want = [stamp_of(k) for k in (0, 3, 4, 6)]
    log = tr.wait_for_poses(len(want))
    assert tr.poses == want, log
    assert log.count('input frame rejected') == 3, log
    assert 'no camera_info' in log and 'not newer than the last frame' in log
    assert len(read_tum_trajectory(tmp_path / 'tracker' / 'trajectory.txt')[0]) == 4
    # frame 3 comes after two frames lost to their content, a wider step; the repeat (5) loses none before 6
    stats = json.loads((tmp_path / 'tracker' / 'tracking_stats.json').read_text())
    assert stats['frames_after_gaps'] == 1, stats


def test_tracker_takes_camera_driver_encodings(tmp_path, ros_env, small_bag, rclpy_node):  # noqa: F811
    """bgra8, yuv422_yuy2 and rgba8 colour are tracked; an unsupported encoding is one error for the topic,
    not one per frame; depth in another frame than colour is one warning."""
    frames, intr = read_bag_frames(small_bag)
    tr = TrackerUnderTest(rclpy_node, tmp_path, ros_env)
    tr.info.publish(intrinsics_to_camera_info(intr))
    time.sleep(0.5)
    alpha = np.full(frames[0].rgb.shape[:2] + (1,), 255, np.uint8)
    colours = {0: numpy_to_image(np.concatenate([frames[0].rgb[..., ::-1], alpha], 2), 'bgra8'),
               1: numpy_to_image(cv2.cvtColor(frames[1].rgb, cv2.COLOR_RGB2YUV_YUYV), 'yuv422_yuy2')}
    for k in (2, 3, 4):
        colours[k] = numpy_to_image(frames[k].rgb[..., 0].copy(), 'mono8')
        colours[k].encoding = 'bayer_rggb8'                       # a raw Bayer stream: not supported
    colours[5] = numpy_to_image(np.concatenate([frames[5].rgb, alpha], 2), 'rgba8')
    for k in range(6):
        depth = depth_to_image(frames[k].depth, '16UC1' if k % 2 else '32FC1')
        colours[k].header.frame_id = 'camera_color_optical_frame'
        depth.header.frame_id = 'camera_color_optical_frame' if k < 5 else 'camera_depth_optical_frame'
        tr.send(colours[k], depth, stamp_of(k))
    want = [stamp_of(k) for k in (0, 1, 5)]
    log = tr.wait_for_poses(len(want))
    assert tr.poses == want, log
    assert log.count('input frame rejected') == 1 and "'bayer_rggb8' is not a colour encoding" in log, log
    assert 'logged once for this topic' in log
    assert log.count('differ: Loopy assumes depth registered') == 1, log


def test_tracker_starts_at_the_initial_pose_with_the_camera_as_mounted(tmp_path, ros_env, small_bag,
                                                                        rclpy_node):  # noqa: F811
    """initial_pose_topic anchors the base's start in map and base_to_camera mounts the camera: the first
    /loopy/pose is their product."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from loopy_msgs_py.frames import extrinsic
    from scipy.spatial.transform import Rotation
    T_init = np.eye(4)
    T_init[:3, :3] = Rotation.from_euler('z', 90, degrees=True).as_matrix()
    T_init[:3, 3] = [1.0, 2.0, 0.0]
    start = PoseWithCovarianceStamped()
    start.header.frame_id = 'map'
    start.pose.pose = matrix_to_pose(T_init)
    rclpy_node.create_publisher(PoseWithCovarianceStamped, '/initialpose', topics.latched_qos()).publish(start)
    mount = [0.1, 0.0, 0.5, -0.5, 0.5, -0.5, 0.5]
    frames, intr = read_bag_frames(small_bag)
    tr = TrackerUnderTest(rclpy_node, tmp_path, ros_env, extra=('-p', 'initial_pose_topic:=/initialpose', '-p',
                                                                f'base_to_camera:={mount}'))
    tr.info.publish(intrinsics_to_camera_info(intr))
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and 'initial pose: base at' not in tr.log_path.read_text():
        time.sleep(0.1)
    for k in range(2):
        tr.send(numpy_to_image(frames[k].rgb, 'rgb8'), depth_to_image(frames[k].depth, '16UC1'), stamp_of(k))
    log = tr.wait_for_poses(2)
    np.testing.assert_allclose(tr.matrices[0], T_init @ extrinsic(mount), atol=1e-6, err_msg=log)


def test_tracker_takes_compressed_transport(tmp_path, ros_env, small_bag, rclpy_node):  # noqa: F811
    """image_transport:=compressed: jpeg / png colour on .../compressed, 16UC1 png and 32FC1 inverse-depth
    compressedDepth on .../compressedDepth."""
    frames, intr = read_bag_frames(small_bag)
    tr = TrackerUnderTest(rclpy_node, tmp_path, ros_env, transport='compressed')
    tr.info.publish(intrinsics_to_camera_info(intr))
    time.sleep(0.5)
    for k in range(4):
        depth = frames[k].depth
        tr.send(numpy_to_compressed(frames[k].rgb, 'jpeg' if k % 2 else 'png'),
                numpy_to_compressed(np.rint(depth * 1000).astype(np.uint16) if k < 2 else depth.astype(np.float32)),
                stamp_of(k))
    want = [stamp_of(k) for k in range(4)]
    log = tr.wait_for_poses(len(want))
    assert tr.poses == want, log
    assert 'input frame rejected' not in log, log


@pytest.mark.parametrize('period,paths', [(0.0, [1, 2, 3]), (600.0, [1])])
def test_the_path_goes_out_at_most_every_path_period(tmp_path, ros_env, small_bag, rclpy_node, period,
                                                     paths):  # noqa: F811
    """A whole path per frame grows with the run; path_period bounds how often it is rebuilt (0: every frame)."""
    from nav_msgs.msg import Path as PathMsg
    got = []
    rclpy_node.create_subscription(PathMsg, topics.PATH, lambda m: got.append(len(m.poses)), topics.latched_qos())
    frames, intr = read_bag_frames(small_bag)
    tr = TrackerUnderTest(rclpy_node, tmp_path, ros_env, extra=('-p', f'path_period:={period}'))
    tr.info.publish(intrinsics_to_camera_info(intr))
    time.sleep(0.5)
    for k in range(3):
        tr.send(numpy_to_image(frames[k].rgb, 'rgb8'), depth_to_image(frames[k].depth, '16UC1'), stamp_of(k))
    log = tr.wait_for_poses(3)
    assert len(tr.poses) == 3, log
    assert got == paths, (got, log)


@pytest.mark.skipif(torch.cuda.is_available(), reason='this machine has a CUDA GPU')
def test_the_cuda_preset_without_a_gpu_is_a_logged_error_and_the_tracker_runs_on_the_cpu(tmp_path, ros_env, small_bag,
                                                                                       rclpy_node):  # noqa: F811
    frames, intr = read_bag_frames(small_bag)
    tr = TrackerUnderTest(rclpy_node, tmp_path, ros_env, preset='cuda')
    tr.info.publish(intrinsics_to_camera_info(intr))
    time.sleep(0.5)
    for k in range(2):
        tr.send(numpy_to_image(frames[k].rgb, 'rgb8'), depth_to_image(frames[k].depth, '16UC1'), stamp_of(k))
    log = tr.wait_for_poses(2)
    assert tr.poses == [stamp_of(0), stamp_of(1)], log
    assert "device 'cuda' asked for, but torch sees no CUDA GPU here; running on the CPU" in log, log
    assert 'tracking on cpu, preset cuda' in log, log


def test_nodes_refuse_unknown_or_mistyped_parameters(tmp_path, ros_env):
    """A typo in a parameter name, or a value of the wrong type, stops the node at start with a message
    naming it, instead of being ignored (or truncated) in silence."""
    cases = [('tracker_node', 'tracking_itres:=3',
              "unknown parameter 'tracking_itres' (did you mean 'tracking_iters'?)"),
             ('tracker_node', 'model_timeout:=soon', "parameter model_timeout: 'soon' is not of type float"),
             ('mapper_node', 'max_pending_frames:=2.5', 'parameter max_pending_frames: 2.5 is not of type int'),
             ('loop_closer_node', 'registration_workers:=many',
              "parameter registration_workers: 'many' is not of type int")]
    procs = [(start(exe, '--params-file', str(preset_file('cpu')), '-p', arg, '-p', f'output_dir:={tmp_path / exe}',
                    env=ros_env), want) for exe, arg, want in cases]
    for proc, want in procs:
        out = proc.communicate(timeout=120)[0]
        assert proc.returncode == 1 and want in out, out
    log = tmp_path / 'ok.log'                                # an integral float is an int: it starts
    ok = start('tracker_node', '--params-file', str(preset_file('cpu')), '-p', 'threads:=1.0',
               '-p', f'output_dir:={tmp_path / "ok"}', env=ros_env, log=log)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and ok.poll() is None and 'iterations x' not in log.read_text():
        time.sleep(0.2)
    assert ok.poll() is None, log.read_text()
    stop(ok)


def test_tracker_parameters_are_described_read_only_or_live(tmp_path, ros_env, rclpy_node):  # noqa: F811
    """Every parameter has a descriptor; run-time ones take effect through the on-set callback, the rest
    refuse a change and say they are read-only; a value outside a range is refused."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient
    tr = TrackerUnderTest(rclpy_node, tmp_path, ros_env)
    client = AsyncParameterClient(rclpy_node, 'tracker')
    assert client.wait_for_services(timeout_sec=30)

    def wait(future):
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not future.done():
            time.sleep(0.05)
        assert future.done()
        return future.result()
    names = ['publish_tf', 'lockstep', 'odom_max_gap_s', 'tracking_iters', 'tracking.huber_delta', 'bow_top_k',
             'submap_rotation_deg']
    described = {d.name: d for d in wait(client.describe_parameters(names)).descriptors}
    assert not described['publish_tf'].read_only and 'run time' in described['publish_tf'].description
    assert described['lockstep'].read_only and described['tracking_iters'].read_only
    assert described['odom_max_gap_s'].floating_point_range[0].to_value == 10.0
    # the configuration's keys are declared from it, given or not: its description, type and range
    cfg = load_preset('cpu')
    for name in ('tracking_iters', 'tracking.huber_delta', 'bow_top_k', 'submap_rotation_deg'):
        value, doc, (lo, hi) = cfg.spec(name)
        d = described[name]
        assert d.description == doc and d.read_only, (name, d)
        ranges = d.integer_range if isinstance(value, int) else d.floating_point_range
        assert (ranges[0].from_value, ranges[0].to_value) == (lo, hi), (name, d)
    declared = wait(client.list_parameters([], 10)).result.names
    assert set(cfg.names()) <= set(declared), sorted(set(cfg.names()) - set(declared))
    got = wait(client.get_parameters(['bow_top_k', 'tracking.huber_delta'])).values
    assert (got[0].integer_value, got[1].double_value) == (1, 3.0)        # the preset's, and the default
    results = wait(client.set_parameters([Parameter('lockstep', value=False), Parameter('publish_tf', value=False),
                                          Parameter('odom_max_gap_s', value=50.0)])).results
    assert not results[0].successful and 'read-only' in results[0].reason
    assert results[1].successful
    assert not results[2].successful
    stop(tr.proc, timeout=60)
