"""Our own wire is untrusted too: malformed model, tracked-frame and correction messages published into the
running tracker, mapper and loop closer are rejected with a log line, and every node keeps running and
saves on stop. And nothing received is ever unpickled or evaluated (a grep of the sources)."""
import re
import time

import numpy as np

from conftest import REPO
from loopy_mapper.decoders import make_decoders
from loopy_msgs_py import topics
from loopy_msgs_py.bags.bag_io import read_bag_frames
from loopy_msgs_py.conversions.camera_info import intrinsics_to_camera_info
from loopy_msgs_py.conversions.image import depth_to_image, numpy_to_image
from loopy_msgs_py.conversions.model import cloud_state_to_msg, tensors_to_multiarray
from loopy_msgs_py.conversions.pointcloud import cloud_to_structured, structured_to_cloud
from loopy_msgs_py.conversions.pose import corrections_to_pose_array, ns_to_stamp
from loopy_msgs_py.conversions.tracked_frame import TrackedFrameRecord, record_to_msg
from loopy_msgs_py.mapping_schedule import FrameSchedule
from loopy_msgs_py.presets import preset_file
from test_dds_processes import rclpy_node, start, stop  # noqa: F401  (rclpy_node is a fixture)


def test_malformed_graph_messages_are_rejected_and_nodes_keep_running(tmp_path, ros_env, small_bag,
                                                                       rclpy_node):  # noqa: F811
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray
    from sensor_msgs.msg import CameraInfo, Image, PointCloud2
    from std_msgs.msg import Float32MultiArray
    node = rclpy_node
    health = {}                                                # /diagnostics: name -> (level, message, values)
    node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, lambda m: health.update(
        {st.name: (st.level, st.message, {kv.key: kv.value for kv in st.values}) for st in m.status}), 10)
    frames, intr = read_bag_frames(small_bag)
    common = ['--params-file', str(preset_file('cpu')), '-p', f'output_dir:={tmp_path}', '-p', 'input_qos:=reliable']
    procs = {exe: start(exe, *common, *extra, env=ros_env, log=tmp_path / f'{exe}.log') for exe, extra in (
        ('tracker_node', ['-p', 'tracking_mode:=neural']),
        ('mapper_node', ['-p', 'mapping_first_iters:=5', '-p', 'mapping_iters:=5']), ('loop_closer_node', []))}
    q, latched, stream = topics.bag_qos(), topics.latched_qos(), topics.stream_qos()
    pub = {'color': node.create_publisher(Image, topics.COLOR_IMAGE, q),
           'depth': node.create_publisher(Image, topics.DEPTH_IMAGE, q),
           'info': node.create_publisher(CameraInfo, topics.COLOR_INFO, q),
           'model': node.create_publisher(PointCloud2, topics.ACTIVE_SUBMAP_MODEL, latched),
           'decoders': node.create_publisher(Float32MultiArray, topics.ACTIVE_SUBMAP_DECODERS, latched),
           'tracked': node.create_publisher(PointCloud2, topics.TRACKED_FRAMES, stream),
           'corrections': node.create_publisher(PoseArray, topics.CORRECTIONS, latched)}
    want = {'color': 3, 'depth': 3, 'info': 3, 'model': 1, 'decoders': 1, 'tracked': 2, 'corrections': 2}
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and any(pub[k].get_subscription_count() < n for k, n in want.items()):
        time.sleep(0.2)
    assert all(pub[k].get_subscription_count() >= n for k, n in want.items()), \
        {k: p.get_subscription_count() for k, p in pub.items()}
    pub['info'].publish(intrinsics_to_camera_info(intr))

    def camera(k, stamp_ns):
        c, d = numpy_to_image(frames[k].rgb, 'rgb8'), depth_to_image(frames[k].depth, '16UC1')
        c.header.stamp = d.header.stamp = ns_to_stamp(stamp_ns)
        pub['color'].publish(c)
        pub['depth'].publish(d)

    # a model whose features are 16-dimensional, for 32-dimensional decoders; then NaN positions
    n = 500
    rng = np.random.default_rng(0)
    state = {'positions': rng.normal(0, 1, (n, 3)).astype(np.float32), 'r_query': np.full(n, 0.02, np.float32),
             'f_geo': np.zeros((n, 16), np.float32), 'f_col': np.zeros((n, 16), np.float32)}
    stamp = ns_to_stamp(1_000_000_000)
    pub['model'].publish(cloud_state_to_msg(state, topics.submap_frame(0), stamp))
    pub['decoders'].publish(tensors_to_multiarray(make_decoders().arrays(), 1_000_000_000, topics.submap_frame(0)))
    time.sleep(1.0)
    nan_state = {**state, 'positions': np.full((n, 3), np.nan, np.float32)}
    pub['model'].publish(cloud_state_to_msg(nan_state, topics.submap_frame(0), ns_to_stamp(1_100_000_000)))
    bad_label = tensors_to_multiarray({'w': np.zeros((2, 2), np.float32)}, 1_200_000_000)
    bad_label.layout.dim[1].label = 'w:2x'
    pub['decoders'].publish(bad_label)
    # tracked frames: not a submap frame, a non-unit quaternion, a cloud that is no record; corrections with
    # a NaN position
    def tracked(stamp_ns, submap_id, qw=1.0):
        msg = record_to_msg(TrackedFrameRecord(stamp_ns, submap_id, np.eye(4), FrameSchedule(1, False, True, False)))
        arr = cloud_to_structured(msg)
        arr['qw'] = qw
        return structured_to_cloud(arr, msg.header.frame_id, msg.header.stamp)
    banana = tracked(2_000_000_000, 0)
    banana.header.frame_id = 'submap_banana'
    pub['tracked'].publish(banana)
    pub['tracked'].publish(tracked(2_033_000_000, 0, qw=3.0))
    pub['tracked'].publish(cloud_state_to_msg(state, topics.submap_frame(0), ns_to_stamp(2_050_000_000)))
    nan_corr = corrections_to_pose_array({0: np.eye(4)}, 'map', ns_to_stamp(3_000_000_000))
    nan_corr.poses[0].position.x = float('nan')
    pub['corrections'].publish(nan_corr)
    expected = {'tracker_node': ['not usable: model features are 16-dimensional', 'model cloud holds non-finite',
                                 "decoder tensor label 'w:2x' is not name:shape", 'corrections rejected: pose has a '
                                 'non-finite position'],
                'mapper_node': ["tracked frame rejected ('submap_banana')", 'non-unit or non-finite quaternion',
                                'expected one record with fields', 'corrections rejected: pose has a non-finite '
                                'position'],
                'loop_closer_node': ["tracked frame rejected ('submap_banana')", 'non-unit or non-finite quaternion',
                                     'expected one record with fields']}
    deadline = time.monotonic() + 60

    def missing():
        return {exe: [w for w in want if w not in (tmp_path / f'{exe}.log').read_text()]
                for exe, want in expected.items()}
    while time.monotonic() < deadline and any(missing().values()):
        time.sleep(0.2)
    assert not any(missing().values()), missing()
    # then input that is well formed but does not fit: a submap that does not exist, corrections for 50
    pub['tracked'].publish(tracked(3_066_000_000, 999))
    camera(1, 3_066_000_000)                                   # the image that pairs with it
    pub['corrections'].publish(corrections_to_pose_array({i: np.eye(4) for i in range(50)}, 'map',
                                                         ns_to_stamp(3_100_000_000)))
    for k in range(2, 6):                                      # the tracker tracks against what it holds
        camera(k, 4_000_000_000 + k * 33_000_000)
        time.sleep(0.5)
    time.sleep(5.0)
    for exe, proc in procs.items():
        assert proc.poll() is None, f'{exe} died:\n' + (tmp_path / f'{exe}.log').read_text()
    # every node reports its health; the tracker's figures count what it tracked
    assert {'tracker: tracking', 'mapper: mapping', 'loop_closer: loop closure'} <= set(health), health
    tracker = health['tracker: tracking'][2]                  # live mode: a frame may supersede another
    assert int(tracker['frames_tracked']) + int(tracker['frames_dropped']) >= 5, health
    assert 'frames_without_pose' in health['mapper: mapping'][2]
    assert 'pgo_runs' in health['loop_closer: loop closure'][2]
    # the final pose graph on demand: with no loop edge yet the loop closer says so
    from std_srvs.srv import Trigger
    client = node.create_client(Trigger, '/loop_closer/optimize')
    assert client.wait_for_service(timeout_sec=30)
    answer = client.call(Trigger.Request(), timeout_sec=60)
    assert answer is not None and not answer.success and 'no loop closure yet' in answer.message
    logs = {exe: stop(proc, timeout=120) for exe, proc in procs.items()}
    assert all(p.returncode == 0 for p in procs.values()), logs
    assert (tmp_path / 'tracker' / 'trajectory.txt').exists() and (tmp_path / 'mapper' / 'submaps.json').exists()


def test_nothing_received_is_unpickled_or_evaluated():
    """pickle, torch.load (a pickle underneath), eval/exec and numpy's allow_pickle=True never appear in the
    product's sources."""
    banned = re.compile(r'\bimport pickle\b|\bpickle\.loads?\b|torch\.load\(|(?<![.\w])eval\(|(?<![.\w])exec\('
                        r'|allow_pickle\s*=\s*True|\bmarshal\.loads?\b|yaml\.load\((?!.*SafeLoader)')
    sources = sorted((REPO / 'src').rglob('*.py'))
    assert len(sources) > 50                                   # the scan sees the product
    hits = [f'{p.relative_to(REPO)}:{i}: {line.strip()}' for p in sources
            for i, line in enumerate(p.read_text().splitlines(), 1) if banned.search(line)]
    assert not hits, hits
