"""Two graphs side by side on one domain, each in its own namespace (``-r __ns:=``): every topic the
nodes open by default is relative, so each graph hears only its own camera and the other's output never
reaches it."""
import json
import time

import numpy as np

from loopy_msgs_py import topics
from loopy_msgs_py.bags.bag_io import iter_bag
from loopy_msgs_py.conversions.pose import stamp_to_ns
from loopy_msgs_py.evaluation.trajectory_metrics import read_tum_trajectory
from loopy_msgs_py.presets import preset_file
from test_dds_processes import rclpy_node, start, stop  # noqa: F401  (rclpy_node is a fixture)

FRAMES = {'/robot_a': (0.0, 0.2), '/robot_b': (0.3, 0.2)}     # (start_offset, duration) of each graph's replay


def test_two_namespaced_graphs_run_side_by_side(tmp_path, ros_env, small_bag, rclpy_node):  # noqa: F811
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import PointCloud2
    poses = {ns: [] for ns in FRAMES}
    models = {ns: 0 for ns in FRAMES}
    pose_subs = {}
    for ns in FRAMES:
        pose_subs[ns] = rclpy_node.create_subscription(
            PoseStamped, ns + topics.POSE, lambda m, ns=ns: poses[ns].append(stamp_to_ns(m.header.stamp)),
            topics.bag_qos())
        rclpy_node.create_subscription(PointCloud2, ns + topics.ACTIVE_SUBMAP_MODEL,
                                       lambda m, ns=ns: models.__setitem__(ns, models[ns] + 1), topics.latched_qos())
    procs = {}
    for ns in FRAMES:
        args = ['-r', f'__ns:={ns}', '--params-file', str(preset_file('cpu')), '-p', 'input_qos:=reliable',
                '-p', f'output_dir:={tmp_path / ns.strip("/")}']
        procs[ns] = [start('tracker_node', *args, '-p', 'lockstep:=true', '-p', 'publish_tf:=false', env=ros_env,
                           log=tmp_path / f'{ns.strip("/")}_tracker.log'),
                     start('mapper_node', *args, env=ros_env, log=tmp_path / f'{ns.strip("/")}_mapper.log')]
    # the pose stream is volatile: replay only once each tracker's publisher has matched this probe
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and min(sub.get_publisher_count() for sub in pose_subs.values()) < 1:
        time.sleep(0.1)
    # that is this reader's side of the match; Fast DDS matches the writer's side on its own announcement, and a
    # pose sent before then is not delivered (CI lost robot_b's first pose once the first frame stopped paying
    # for the TSDF allocation, 0.35 s, that had left discovery the time)
    time.sleep(2.0)
    players = {}
    for ns, (offset, duration) in FRAMES.items():
        waits = [f'{ns}{topics.COLOR_IMAGE}=2', f'{ns}{topics.TRACKED_FRAMES}=1', f'{ns}{topics.POSE}=1']
        players[ns] = start('bag_player_node', '-r', f'__ns:={ns}', '-p', f'bag:={small_bag}', '-p', 'rate:=0.0',
                            '-p', 'lockstep:=true', '-p', f'start_offset:={offset}', '-p', f'duration:={duration}',
                            '-p', f'wait_for:={json.dumps(waits)}', env=ros_env,
                            log=tmp_path / f'{ns.strip("/")}_player.log')
    deadline = time.monotonic() + 600
    nodes = [proc for ns in FRAMES for proc in procs[ns]]
    while time.monotonic() < deadline and any(p.poll() is None for p in players.values()):
        assert all(proc.poll() is None for proc in nodes), 'a node died (its log is under tmp_path)'
        time.sleep(0.5)
    assert all(p.returncode == 0 for p in players.values()), {ns: p.returncode for ns, p in players.items()}
    time.sleep(1.0)
    for ns in FRAMES:
        for proc in procs[ns]:
            assert proc.poll() is None, f'a node of {ns} died'
            stop(proc, timeout=120)
    images = [(m.stamp_ns, stamp_to_ns(m.decode().header.stamp)) for m in iter_bag(small_bag, {topics.COLOR_IMAGE})]
    for ns, (offset, duration) in FRAMES.items():
        t0 = images[0][0] + int(offset * 1e9)            # the player's span: [t0, t0 + duration]
        want = [stamp for log, stamp in images if t0 <= log <= t0 + int(duration * 1e9)]
        assert len(want) >= 4
        tracked = read_tum_trajectory(tmp_path / ns.strip('/') / 'tracker' / 'trajectory.txt')[0]
        # the tracker's own record first (it heard its camera's every frame and no other), then the probe's
        assert len(tracked) == len(want) and np.allclose(tracked, np.array(want) * 1e-9, atol=2e-6), (ns, tracked)
        assert poses[ns] == want, ns              # every frame of its own replay, in order, and no other
        assert models[ns] >= 1, ns                # its own mapper answered under the namespace
    assert not set(poses['/robot_a']) & set(poses['/robot_b'])
