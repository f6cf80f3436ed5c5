"""The tracker node against bad input on real DDS: clear errors in its log, nothing lost, it keeps going."""
import time

import numpy as np

from loopy_msgs_py import topics
from loopy_msgs_py.bags.bag_io import read_bag_frames
from loopy_msgs_py.conversions.camera_info import intrinsics_to_camera_info
from loopy_msgs_py.conversions.image import depth_to_image, numpy_to_image
from loopy_msgs_py.conversions.pose import ns_to_stamp, stamp_to_ns
from loopy_msgs_py.evaluation.trajectory_metrics import read_tum_trajectory
from loopy_msgs_py.presets import preset_file
from test_dds_processes import rclpy_node, start, stop  # noqa: F401  (rclpy_node is a fixture)


def test_tracker_logs_bad_frames_and_tracks_the_good_ones(tmp_path, ros_env, small_bag, rclpy_node):  # noqa: F811
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import CameraInfo, Image
    node = rclpy_node
    frames, intr = read_bag_frames(small_bag)
    q = topics.bag_qos()
    pubs = {t: node.create_publisher(Image, t, q) for t in (topics.COLOR_IMAGE, topics.DEPTH_IMAGE)}
    info_pub = node.create_publisher(CameraInfo, topics.COLOR_INFO, q)
    poses = []
    node.create_subscription(PoseStamped, topics.POSE, lambda m: poses.append(stamp_to_ns(m.header.stamp)), q)
    tracker = start('tracker_node', '--params-file', str(preset_file('cpu')), '-p', 'input_qos:=reliable',
                    '-p', 'lockstep:=true', '-p', 'model_timeout:=0.5', '-p', f'output_dir:={tmp_path}', env=ros_env,
                    log=tmp_path / 'tracker.log')
    writers = [*pubs.values(), info_pub]
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and min(w.get_subscription_count() for w in writers) < 1:
        time.sleep(0.1)
    assert min(w.get_subscription_count() for w in writers) >= 1, 'tracker_node never subscribed'

    def send(k, color=None, depth=None, stamp_ns=None):
        stamp = ns_to_stamp(stamp_ns if stamp_ns is not None else 1_000_000_000 + k * 33_000_000)
        c = color if color is not None else numpy_to_image(frames[k].rgb, 'rgb8')
        d = depth if depth is not None else depth_to_image(frames[k].depth, '16UC1')
        c.header.stamp = d.header.stamp = stamp
        pubs[topics.COLOR_IMAGE].publish(c)
        pubs[topics.DEPTH_IMAGE].publish(d)
        time.sleep(0.3)

    send(0)                                                    # before any camera_info: held, not lost
    deadline = time.monotonic() + 30                           # a large first sample may need a resend
    while time.monotonic() < deadline and 'no camera_info' not in (tmp_path / 'tracker.log').read_text():
        time.sleep(0.1)
    info_pub.publish(intrinsics_to_camera_info(intr))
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
    deadline = time.monotonic() + 90
    want = [1_000_000_000 + k * 33_000_000 for k in (0, 3, 4, 6)]
    while time.monotonic() < deadline and len(poses) < len(want):
        time.sleep(0.2)
    assert tracker.poll() is None, 'tracker_node died on bad input'
    log = stop(tracker, timeout=60)
    assert poses == want, log
    assert log.count('input frame rejected') == 3, log
    assert 'no camera_info' in log and 'not newer than the last frame' in log
    assert len(read_tum_trajectory(tmp_path / 'tracker' / 'trajectory.txt')[0]) == 4
