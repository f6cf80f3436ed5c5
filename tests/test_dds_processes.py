"""Bag player and recorder as real processes over real DDS (Fast DDS with the Loopy profile)."""
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import LIVE_PROCESSES, REPO, VENV_BIN
from loopy_msgs_py import topics
from loopy_msgs_py.bags.bag_io import bag_topics, iter_bag, latched_topics, read_bag_frames, write_dataset_bag
from loopy_msgs_py.conversions.image import image_to_depth, image_to_rgb
from loopy_msgs_py.datasets import open_dataset


def start(name, *ros_args, env, log=None, netns=None):
    """The node as its own process; its output goes to a pipe, or to the file ``log`` to watch it running;
    ``netns``: inside that network namespace (ip netns exec execs it, so the pid is the node's)."""
    out = open(log, 'w') if log else subprocess.PIPE
    prefix = ['ip', 'netns', 'exec', netns] if netns else []
    proc = subprocess.Popen([*prefix, str(VENV_BIN / name), '--ros-args', *ros_args], env=env,
                            stdout=out, stderr=subprocess.STDOUT, text=True)
    proc.log_path = log
    LIVE_PROCESSES.append(proc)
    return proc


def stop(proc, timeout=30):
    proc.send_signal(2)
    out, _ = proc.communicate(timeout=timeout)
    return Path(proc.log_path).read_text() if proc.log_path else out


def use_ros_env(ros_env, monkeypatch):
    """This test process joins the test's DDS set-up (domain, profile, logs) for a node of its own."""
    for k in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE', 'ROS_DOMAIN_ID', 'ROS_LOG_DIR',
              'RMW_IMPLEMENTATION', 'ROS_AUTOMATIC_DISCOVERY_RANGE'):
        monkeypatch.setenv(k, ros_env[k])


@pytest.fixture
def rclpy_node(ros_env, monkeypatch):
    """A node in the test process itself (a separate process from the nodes under test)."""
    use_ros_env(ros_env, monkeypatch)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    node = rclpy.create_node('test_probe', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop_flag = threading.Event()
    th = threading.Thread(target=lambda: [ex.spin_once(timeout_sec=0.05) for _ in iter(stop_flag.is_set, True)])
    th.start()
    yield node
    stop_flag.set()
    th.join()
    node.destroy_node()
    rclpy.shutdown(context=ctx)


def test_player_to_recorder_decodes_compressed(tmp_path, ros_env, small_sequence):
    bag = write_dataset_bag(open_dataset(small_sequence), tmp_path / 'in', compressed_images=True,
                            color_format='png')
    rec = start('bag_recorder_node', '-p', f'output:={tmp_path / "rec.mcap"}', env=ros_env)
    player = start('bag_player_node', '-p', f'bag:={bag}', '-p', 'rate:=0.0',
                   '-p', 'wait_for:=[' + ', '.join(f'"{t}=1"' for t in (
                       topics.COLOR_IMAGE, topics.DEPTH_IMAGE, topics.COLOR_INFO, topics.GROUND_TRUTH_POSE,
                       topics.CLOCK)) + ']', env=ros_env)
    out = player.communicate(timeout=60)[0]
    assert player.returncode == 0, out
    time.sleep(0.5)
    rec_out = stop(rec)
    assert rec.returncode == 0, rec_out
    t = bag_topics(tmp_path / 'rec.mcap')
    for topic in (topics.COLOR_IMAGE, topics.DEPTH_IMAGE, topics.COLOR_INFO, topics.GROUND_TRUTH_POSE, topics.CLOCK):
        assert t[topic][1] == 24, (topic, t)
    assert t[topics.COLOR_IMAGE][0] == 'sensor_msgs/msg/Image'           # decoded from .../compressed
    frames, _ = read_bag_frames(bag)
    msgs = [m.decode() for m in iter_bag(tmp_path / 'rec.mcap', {topics.COLOR_IMAGE, topics.DEPTH_IMAGE})]
    colors = [m for m in msgs if m.encoding == 'rgb8']
    depths = [m for m in msgs if m.encoding == '16UC1']
    np.testing.assert_array_equal(image_to_rgb(colors[5]), frames[5].rgb)
    np.testing.assert_allclose(image_to_depth(depths[5]), frames[5].depth, atol=1e-6)


def test_latched_topic_is_recorded_and_replayed_latched(tmp_path, ros_env, rclpy_node):
    """A latched topic published before the recorder starts is still recorded, its transient-local QoS is
    stored as offered_qos_profiles, and the player offers it latched again (a stream stays volatile)."""
    from rclpy.qos import DurabilityPolicy
    from std_msgs.msg import String
    latched = rclpy_node.create_publisher(String, '/test/config', topics.latched_qos())
    stream = rclpy_node.create_publisher(String, '/test/chatter', topics.bag_qos())
    latched.publish(String(data='set once, before anyone records'))
    rec = start('bag_recorder_node', '-p', f'output:={tmp_path / "rec.mcap"}',
                '-p', 'topics:=["/test/config", "/test/chatter"]', env=ros_env)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and min(p.get_subscription_count() for p in (latched, stream)) < 1:
        time.sleep(0.1)
    for k in range(3):
        stream.publish(String(data=f'tick {k}'))
    time.sleep(1.0)
    rec_out = stop(rec)
    t = bag_topics(tmp_path / 'rec.mcap')
    assert t['/test/config'][1] == 1 and t['/test/chatter'][1] == 3, (t, rec_out)
    assert set(latched_topics(tmp_path / 'rec.mcap')) == {'/test/config'}
    rclpy_node.destroy_publisher(latched)
    rclpy_node.destroy_publisher(stream)
    player = start('bag_player_node', '-p', f'bag:={tmp_path / "rec.mcap"}', '-p', 'rate:=0.0',
                   '-p', 'wait_for:=["/test/chatter=1"]', env=ros_env)    # holds until a reader joins
    offered = {}
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and len(offered) < 2:
        offered = {topic: [i.qos_profile.durability for i in rclpy_node.get_publishers_info_by_topic(topic)]
                   for topic in ('/test/config', '/test/chatter')}
        offered = {k: v for k, v in offered.items() if v}
        time.sleep(0.1)
    player.kill()
    player.communicate(timeout=30)
    assert offered == {'/test/config': [DurabilityPolicy.TRANSIENT_LOCAL],
                       '/test/chatter': [DurabilityPolicy.VOLATILE]}, offered


def test_offset_duration_and_rate(tmp_path, ros_env, small_bag):
    rec = start('bag_recorder_node', '-p', f'output:={tmp_path / "rec.mcap"}',
                '-p', f'topics:=["{topics.GROUND_TRUTH_POSE}"]', env=ros_env)
    player = start('bag_player_node', '-p', f'bag:={small_bag}', '-p', 'rate:=2.0', '-p', 'start_offset:=0.09',
                   '-p', 'duration:=0.5', '-p', f'wait_for:=["{topics.GROUND_TRUTH_POSE}=1"]', env=ros_env)
    out = player.communicate(timeout=60)[0]
    assert player.returncode == 0, out
    time.sleep(0.3)
    stop(rec)
    recv = [m.stamp_ns for m in iter_bag(tmp_path / 'rec.mcap')]
    stamps = [m.decode().header.stamp for m in iter_bag(tmp_path / 'rec.mcap')]
    assert len(recv) == 15                       # frames 3..17 of a 30 fps bag: [0.09 s, 0.59 s]
    assert stamps[0].nanosec // 10**6 in (99, 100)
    # replayed at twice real time: 14 frame gaps of 1/30 s take about 0.23 s, never much less
    assert (recv[-1] - recv[0]) * 1e-9 > 0.2


def test_lockstep_waits_for_each_ack_and_sim_time(tmp_path, ros_env, small_bag, rclpy_node):
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import Image
    from std_msgs.msg import Header
    node = rclpy_node
    events, clocks = [], []
    ack_pub = node.create_publisher(Header, topics.PLAYER_ACK, topics.stream_qos())
    lock = threading.Lock()
    pending = []

    def on_image(msg):
        with lock:
            events.append(('image', msg.header.stamp.sec, msg.header.stamp.nanosec))
            pending.append(msg.header.stamp)

    node.create_subscription(Image, topics.COLOR_IMAGE, on_image, topics.bag_qos())
    node.create_subscription(Clock, topics.CLOCK, lambda m: clocks.append(m.clock), 10)
    player = start('bag_player_node', '-p', f'bag:={small_bag}', '-p', 'lockstep:=true',
                   '-p', f'wait_for:=["{topics.COLOR_IMAGE}=1"]', '-p', 'ack_timeout:=30.0', env=ros_env)
    acked = 0
    deadline = time.monotonic() + 90
    while acked < 24 and time.monotonic() < deadline:
        time.sleep(0.02)
        with lock:
            if not pending:
                continue
            stamp = pending.pop(0)
            assert not pending, 'the player sent a frame before the previous one was acknowledged'
        time.sleep(0.05)                       # a slow consumer
        ack_pub.publish(Header(stamp=stamp, frame_id='test'))
        acked += 1
    out = player.communicate(timeout=60)[0]
    assert player.returncode == 0, out
    assert acked == 24 and 'no ack' not in out
    assert len(clocks) == 24 and clocks[0].sec == 1_700_000_000


def test_large_best_effort_messages_arrive_between_processes(tmp_path, ros_env, rclpy_node):
    """A 3.2 MB PointCloud2 stream, best effort, publisher in another process: the SHM profile delivers it."""
    from sensor_msgs.msg import PointCloud2
    got = []
    rclpy_node.create_subscription(PointCloud2, '/big', lambda m: got.append(len(m.data)), topics.sensor_qos(10))
    script = '''
import sys, time, numpy as np
sys.argv = ['big']
from loopy_msgs_py.process_env import apply_ros_environment
apply_ros_environment()
import rclpy
from loopy_msgs_py import topics
from loopy_msgs_py.conversions.pointcloud import xyz_rgb_to_cloud
rclpy.init()
n = rclpy.create_node('big_pub')
pub = n.create_publisher(__import__('sensor_msgs.msg', fromlist=['PointCloud2']).PointCloud2, '/big', topics.sensor_qos(10))
msg = xyz_rgb_to_cloud(np.zeros((50_000, 3), np.float32), extra={'f': np.zeros((50_000, 13), np.float32)})
t0 = time.monotonic()
while pub.get_subscription_count() == 0 and time.monotonic() - t0 < 20:
    time.sleep(0.05)
time.sleep(0.5)
for i in range(30):
    pub.publish(msg)
    time.sleep(0.1)
time.sleep(0.5)
print(len(msg.data))
'''
    r = subprocess.run([sys.executable, '-c', script], env=ros_env, capture_output=True, text=True, timeout=90)
    assert r.returncode == 0, r.stderr
    size = int(r.stdout.strip().splitlines()[-1])
    assert size == 50_000 * 4 * 16
    time.sleep(0.5)
    assert len(got) >= 27 and all(g == size for g in got), len(got)


def test_player_rejects_bad_parameters(tmp_path, ros_env, small_bag):
    r = subprocess.run([str(VENV_BIN / 'bag_player_node'), '--ros-args', '-p', f'bag:={small_bag}', '-p', 'rate:=-1.0'],
                       env=ros_env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and 'rate must be >= 0' in r.stderr
    r = subprocess.run([str(VENV_BIN / 'bag_player_node'), '--ros-args', '-p', f'bag:={tmp_path / "missing"}'],
                       env=ros_env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 1 and 'does not exist' in r.stderr


def test_player_streams_a_long_bag_in_bounded_memory(tmp_path, ros_env, small_sequence):
    """2,000 compressed 320x240 frames decode to 770 MB of raw images: the player streams them from disk and
    stays under 500 MB (it held every decoded frame before). The frames are the small sequence's, upscaled,
    encoded once and written again and again at 30 Hz."""
    import cv2
    from loopy_msgs_py.bags.bag_io import BagWriter
    from loopy_msgs_py.conversions.image import numpy_to_compressed
    from loopy_msgs_py.conversions.pose import ns_to_stamp
    ds = open_dataset(small_sequence)
    encoded = [(numpy_to_compressed(cv2.resize(f.rgb, (320, 240)), 'jpeg'),
                numpy_to_compressed(np.rint(cv2.resize(f.depth, (320, 240), interpolation=cv2.INTER_NEAREST) * 1000)
                                    .astype(np.uint16))) for f in (ds[i] for i in range(len(ds)))]
    bag = tmp_path / 'long'
    with BagWriter(bag) as writer:
        for i in range(2000):
            ns = 1_700_000_000_000_000_000 + i * 33_333_333
            for topic, msg in zip(topics.camera_topics('compressed')[:2], encoded[i % len(encoded)]):
                msg.header.stamp = ns_to_stamp(ns)
                writer.write(topic, msg, ns)
    player = start('bag_player_node', '-p', f'bag:={bag}', '-p', 'rate:=0.0', '-p', 'publish_clock:=false',
                   env=ros_env, log=tmp_path / 'player.log')
    peak_kb = 0
    while player.poll() is None:
        try:
            status = Path(f'/proc/{player.pid}/status').read_text()
            peak_kb = max(peak_kb, int(status.split('VmHWM:')[1].split()[0]))
        except (FileNotFoundError, IndexError, ProcessLookupError):
            pass
        time.sleep(0.1)
    log = (tmp_path / 'player.log').read_text()
    assert player.returncode == 0 and 'finished: 2000 frames published' in log, log
    assert 0 < peak_kb < 500 * 1024, f'player peak RSS {peak_kb / 1024:.0f} MB'


PUBLISH_BLOBS = """
import sys, time
import rclpy
from std_msgs.msg import String
from loopy_probe_msgs.msg import Blob
rclpy.init()
node = rclpy.create_node('blob_talker')
blob, text = node.create_publisher(Blob, '/test/blob', 10), node.create_publisher(String, '/test/text', 10)
deadline = time.monotonic() + 60
while time.monotonic() < deadline and text.get_subscription_count() < 1:
    rclpy.spin_once(node, timeout_sec=0.1)
for k in range(5):
    blob.publish(Blob(payload=[k]))
    text.publish(String(data=f'text {k}'))
    time.sleep(0.1)
time.sleep(1.0)
"""


def test_recorder_skips_a_type_it_cannot_import_and_records_the_rest(tmp_path, ros_env):
    """A driver's custom message the recorder's environment lacks (here a package built for the talker alone)
    is one warning, and every other topic is still recorded."""
    pkg = tmp_path / 'loopy_probe_msgs'
    (pkg / 'msg').mkdir(parents=True)
    (pkg / 'msg' / 'Blob.msg').write_text('uint8[] payload\n')
    (pkg / 'package.xml').write_text(
        (REPO / 'scripts' / 'tf2_msgs' / 'package.xml').read_text().replace('tf2_msgs', 'loopy_probe_msgs'))
    (pkg / 'CMakeLists.txt').write_text(
        'cmake_minimum_required(VERSION 3.5)\nproject(loopy_probe_msgs)\nfind_package(ament_cmake REQUIRED)\n'
        'find_package(rosidl_default_generators REQUIRED)\n'
        'rosidl_generate_interfaces(${PROJECT_NAME} "msg/Blob.msg")\nament_package()\n')
    prefix = tmp_path / 'install'
    subprocess.run(['bash', str(REPO / 'scripts' / 'build_interfaces.sh'), str(pkg), str(prefix)], check=True,
                   timeout=600)
    site = next(prefix.glob('lib/python3*/site-packages'))
    talker_env = dict(ros_env, PYTHONPATH=f'{site}:{ros_env.get("PYTHONPATH", "")}',
                      LD_LIBRARY_PATH=f'{prefix / "lib"}:{ros_env.get("LD_LIBRARY_PATH", "")}',
                      AMENT_PREFIX_PATH=f'{prefix}:{ros_env.get("AMENT_PREFIX_PATH", "")}')
    rec = start('bag_recorder_node', '-p', f'output:={tmp_path / "rec.mcap"}', env=ros_env)
    talker = subprocess.run([sys.executable, '-c', PUBLISH_BLOBS], env=talker_env, capture_output=True, text=True,
                            timeout=120)
    assert talker.returncode == 0, talker.stderr
    log = stop(rec)
    assert bag_topics(tmp_path / 'rec.mcap')['/test/text'][1] == 5, log
    assert '/test/blob' not in bag_topics(tmp_path / 'rec.mcap')
    assert log.count('/test/blob: type loopy_probe_msgs/msg/Blob') == 1, log


def test_a_busy_live_input_counts_the_frames_it_never_received(ros_env, monkeypatch):
    """A node busy while the camera sends: the best-effort queue (5 deep) keeps the newest frames and the rest
    never reach it. RGBDInput counts them from the writer's sequence numbers, so that every frame sent is
    delivered, never received, or received unpaired (the soak lost 2,237 of 3,000 frames without a count)."""
    use_ros_env(ros_env, monkeypatch)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import CameraInfo, Image
    from loopy_msgs_py.bags.bag_io import frame_messages
    from loopy_msgs_py.conversions.pose import ns_to_stamp
    from loopy_msgs_py.camera_model import Intrinsics
    from loopy_msgs_py.rgbd_input import RGBDInput
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(ros_env['ROS_DOMAIN_ID']))
    try:
        node = rclpy.create_node('busy_input', context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        got = []
        inp = RGBDInput(node, lambda stamp, rgb, depth, intr: got.append(stamp))
        pubs = [node.create_publisher(t, name, topics.sensor_qos(50))
                for t, name in zip((Image, Image, CameraInfo), topics.camera_topics())]
        intr = Intrinsics(32, 24, 40.0, 40.0, 15.5, 11.5)
        rgb, depth = np.full((24, 32, 3), 90, np.uint8), np.full((24, 32), 1.5, np.float32)

        def send(k):
            for pub, m in zip(pubs, frame_messages(rgb, depth, intr, ns_to_stamp(10**18 + k * 33_333_333))):
                pub.publish(m)

        def spin_until_idle():
            end = time.monotonic() + 2.0
            while time.monotonic() < end:
                ex.spin_once(timeout_sec=0.05)

        deadline = time.monotonic() + 10
        while len(got) < 1 and time.monotonic() < deadline:       # discovery, then one frame through
            send(0)
            spin_until_idle()
        assert got, 'no frame reached the input'
        sent_after = 30
        first = len(got) + inp.not_received + inp.unpaired
        for k in range(1, sent_after + 1):                           # the node is busy: nothing is taken
            send(k)
        spin_until_idle()
        accounted = len(got) + inp.not_received + inp.unpaired - first
        assert inp.not_received > 0, (len(got), inp.not_received, inp.unpaired)
        assert accounted == sent_after, (len(got), inp.not_received, inp.unpaired)
    finally:
        rclpy.shutdown(context=ctx)
