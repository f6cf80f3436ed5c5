"""The graph's services over DDS: ~/reset on one node resets the whole graph (the tracker, mapper and loop
closer all start over, so frames after it start at submap 0 again and only they are saved), and the
mapper's ~/finalize runs without blocking the node (it answers other requests meanwhile)."""
import json
import time

from loopy_msgs_py import topics
from loopy_msgs_py.evaluation.trajectory_metrics import read_tum_trajectory
from loopy_msgs_py.presets import preset_file
from test_dds_processes import rclpy_node, start, stop  # noqa: F401  (rclpy_node is a fixture)


def replay(bag, ros_env, log, offset=0.0):
    waits = [f'{topics.COLOR_IMAGE}=3', f'{topics.TRACKED_FRAMES}=2', f'{topics.KEYFRAMES}=1']
    player = start('bag_player_node', '-p', f'bag:={bag}', '-p', 'rate:=0.0', '-p', 'lockstep:=true',
                   '-p', f'start_offset:={offset}', '-p', 'duration:=0.2', '-p', f'wait_for:={json.dumps(waits)}', env=ros_env, log=log)
    assert player.wait(timeout=300) == 0, log.read_text()


def call(client, request, timeout=30):
    future = client.call_async(request)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not future.done():
        time.sleep(0.05)
    return future


def test_reset_on_the_tracker_resets_mapper_and_loop_closer(tmp_path, ros_env, small_bag, rclpy_node):  # noqa: F811
    from geometry_msgs.msg import PoseStamped
    from std_srvs.srv import Trigger
    keyframes = []
    rclpy_node.create_subscription(PoseStamped, topics.KEYFRAMES, lambda m: keyframes.append(m.header.frame_id),
                                   topics.stream_qos())
    args = ['--params-file', str(preset_file('cpu')), '-p', 'input_qos:=reliable', '-p', f'output_dir:={tmp_path}']
    logs = {name: tmp_path / f'{name}.log' for name in ('tracker', 'mapper', 'loop_closer')}
    nodes = {'tracker': start('tracker_node', *args, '-p', 'lockstep:=true', env=ros_env, log=logs['tracker']),
             'mapper': start('mapper_node', *args, env=ros_env, log=logs['mapper']),
             'loop_closer': start('loop_closer_node', *args, env=ros_env, log=logs['loop_closer'])}
    replay(small_bag, ros_env, tmp_path / 'player1.log')
    first = list(keyframes)
    client = rclpy_node.create_client(Trigger, '/tracker/reset')
    assert client.wait_for_service(timeout_sec=30)
    future = call(client, Trigger.Request())
    assert future.done() and future.result().success
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not all('graph reset' in log.read_text() for log in logs.values()):
        time.sleep(0.2)
    assert all('graph reset' in log.read_text() for log in logs.values()), {k: v.read_text()[-500:] for k, v in logs.items()}
    # later frames (a replay of the same stamps would meet the tracker's latched acks of the first one)
    replay(small_bag, ros_env, tmp_path / 'player2.log', offset=0.3)
    time.sleep(1.0)
    for name, proc in nodes.items():
        assert proc.poll() is None, f'{name} died: {logs[name].read_text()[-2000:]}'
        stop(proc, timeout=120)
    second = keyframes[len(first):]
    assert first[0] == second[0] == 'submap_0', (first, second)                        # submap ids anew
    n = len(read_tum_trajectory(tmp_path / 'tracker' / 'trajectory.txt')[0])
    saved = json.loads((tmp_path / 'mapper' / 'submaps.json').read_text())
    assert n == saved['frames'] >= 5 and len(saved['submaps']) == len(second)          # only what came after
    assert 'submaps and their loop edges dropped' in logs['loop_closer'].read_text()


def test_finalize_leaves_the_mapper_answering(tmp_path, ros_env, small_bag, rclpy_node):  # noqa: F811
    from rcl_interfaces.srv import GetParameters
    from std_srvs.srv import Trigger
    args = ['--params-file', str(preset_file('cpu')), '-p', 'input_qos:=reliable', '-p', f'output_dir:={tmp_path}']
    logs = {name: tmp_path / f'{name}.log' for name in ('tracker', 'mapper')}
    nodes = {'tracker': start('tracker_node', *args, '-p', 'lockstep:=true', env=ros_env, log=logs['tracker']),
             'mapper': start('mapper_node', *args, env=ros_env, log=logs['mapper'])}
    waits = [f'{topics.COLOR_IMAGE}=2', f'{topics.TRACKED_FRAMES}=1']
    player = start('bag_player_node', '-p', f'bag:={small_bag}', '-p', 'rate:=0.0', '-p', 'lockstep:=true',
                   '-p', f'wait_for:={json.dumps(waits)}', env=ros_env, log=tmp_path / 'player.log')
    assert player.wait(timeout=300) == 0
    finalize = rclpy_node.create_client(Trigger, '/mapper/finalize')
    params = rclpy_node.create_client(GetParameters, '/mapper/get_parameters')
    assert finalize.wait_for_service(timeout_sec=30) and params.wait_for_service(timeout_sec=30)
    pending = finalize.call_async(Trigger.Request())
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and 'finalize: fused' not in logs['mapper'].read_text():
        time.sleep(0.1)
    answered = call(params, GetParameters.Request(names=['mesh_every']))
    assert answered.done() and not pending.done(), logs['mapper'].read_text()[-2000:]   # served mid-finalize
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and not pending.done():
        time.sleep(0.2)
    assert pending.done() and pending.result().success, logs['mapper'].read_text()[-2000:]
    assert json.loads(pending.result().message)['mesh_vertices'] > 0
    for proc in nodes.values():
        stop(proc, timeout=120)
    assert 'finalize: refined' in logs['mapper'].read_text()
