"""The live graph end to end: tracker, mapper, player and recorder as separate processes on real DDS."""
import json
import os
import re

import numpy as np
import open3d as o3d

from conftest import BUNDLED_BAG, VENV_BIN, recorded_submap_ids, run_exe
from loopy_msgs_py import topics
from loopy_msgs_py.bags.bag_io import bag_topics, iter_bag
from loopy_msgs_py.conversions.model import msg_to_cloud_state, multiarray_to_tensors
from loopy_msgs_py.conversions.pose import odometry_to_matrix, pose_stamped_to_matrix, stamp_to_ns, transform_to_matrix
from loopy_msgs_py.frames import OPTICAL_IN_BASE
from loopy_msgs_py.evaluation.trajectory_metrics import read_tum_trajectory


def test_graph_on_the_first_second_of_the_bundled_bag(tmp_path, ros_env):
    """README command (1) on the bundled bag's first second, with the Foxglove bridge: every node, the outputs
    a user takes home, and the launcher's own report (one graph run serves all of it)."""
    from test_foxglove_bridge import free_port
    out = tmp_path / 'out'
    r = run_exe('loopy-slam', 'run', '--bag', str(BUNDLED_BAG), '--preset', 'cpu', '--out', str(out),
                '--duration', '1.0', '--domain-id', ros_env['ROS_DOMAIN_ID'], '--foxglove', str(free_port()),
                env=ros_env, timeout=900)
    m = json.loads((out / 'metrics.json').read_text())
    n = 31                                                     # frames in the first second (30 fps)
    assert m['frames_in'] == n and m['frames_tracked'] == n
    procs = m['processes']
    assert {'tracker_node', 'mapper_node', 'player', 'recorder'} <= set(procs)
    assert len(set(procs.values())) == len(procs) and os.getpid() not in procs.values()
    installed = {p.name for p in VENV_BIN.iterdir()}
    expected_missing = [x for x in ('tracker_node', 'mapper_node', 'loop_closer_node') if x not in installed]
    assert m['nodes_missing'] == expected_missing and ('NOT INSTALLED YET' in r.stdout) == bool(expected_missing)
    assert {'frames_tracked', 'frames_dropped', 'wall_s', 'fps', 'submaps'} <= set(m)
    assert (out / 'logs' / 'player.log').exists() and (out / 'logs' / 'recorder.log').exists()
    assert 'foxglove_bridge' in procs and 'Foxglove WebSocket on ws://' in \
        (out / 'logs' / 'foxglove_bridge.log').read_text()
    assert all(m['peak_rss_mb'][name] > 50 for name in ('tracker_node', 'mapper_node'))
    rec = bag_topics(out / 'output.mcap')
    for topic in (topics.POSE, topics.ODOMETRY, topics.PLAYER_ACK, topics.GROUND_TRUTH_POSE):
        assert rec[topic][1] == n, topic
    assert topics.COLOR_IMAGE not in rec                        # camera streams are not re-recorded
    mapped = rec[topics.ACTIVE_SUBMAP_MODEL][1]
    assert mapped >= n // 5 and rec[topics.ACTIVE_SUBMAP_DECODERS][1] == mapped
    # one map cloud per mapped frame, and one more per loop-closure correction that moved the map
    corrections = rec.get(topics.CORRECTIONS, (None, 0))[1]
    assert mapped <= rec[topics.MAP_CLOUD][1] <= mapped + corrections and rec[topics.SUBMAP_CLOUDS][1] == mapped
    assert rec[topics.KEYFRAMES][1] == m['submaps'] == len(recorded_submap_ids(out / 'output.mcap')) >= 1
    assert rec[topics.PATH][0] == 'nav_msgs/msg/Path'
    # the model as it went over the wire decodes into points and decoder tensors
    last = [msg for msg in iter_bag(out / 'output.mcap', {topics.ACTIVE_SUBMAP_MODEL, topics.ACTIVE_SUBMAP_DECODERS})]
    cloud = msg_to_cloud_state([x for x in last if x.topic == topics.ACTIVE_SUBMAP_MODEL][-1].decode())
    stamp, frame_id, tensors = multiarray_to_tensors([x for x in last if x.topic == topics.ACTIVE_SUBMAP_DECODERS][-1].decode())
    assert len(cloud['positions']) > 1000 and cloud['f_geo'].shape[1] == 32
    assert frame_id.startswith('submap_') and any(k.startswith('color.') for k in tensors)
    check_tf_composes_to_the_pose(out / 'output.mcap', n, m['submaps'])
    # what a user takes home: trajectory, map, the nodes' own saves
    stamps, poses = read_tum_trajectory(out / 'trajectory.txt')
    assert len(stamps) == n and np.allclose(poses[0], OPTICAL_IN_BASE, atol=1e-6)   # z-up map, base at the origin
    assert m['ate_rmse_m'] < 0.05
    assert len(o3d.io.read_point_cloud(str(out / 'map.ply')).points) > 1000
    saved = json.loads((out / 'mapper' / 'submaps.json').read_text())
    assert saved['frames'] == n and len(saved['submaps']) == m['submaps']
    assert len(read_tum_trajectory(out / 'tracker' / 'trajectory.txt')[0]) == n
    # the launcher called /mapper/finalize: fused model, mesh, scores against the bag's GT mesh
    assert (out / 'mesh.ply').exists() and (out / 'mapper' / 'model.safetensors').exists()
    assert m['points_after_fusion'] <= m['points_before_fusion'] and m['psnr_db'] > 12
    assert {'f1_1cm', 'precision_1cm', 'recall_1cm', 'depth_l1_m', 'ssim', 'model_bytes'} <= set(m)
    # ... and published the mesh for RViz / Foxglove: one latched TRIANGLE_LIST, the triangles of mesh.ply
    meshes = [x.decode() for x in iter_bag(out / 'output.mcap', {topics.MESH})]
    triangles = len(o3d.io.read_triangle_mesh(str(out / 'mesh.ply')).triangles)
    assert len(meshes) == 1 and meshes[0].header.frame_id == topics.MAP_FRAME
    assert triangles > 0 and len(meshes[0].points) == len(meshes[0].colors) == 3 * triangles


def check_tf_composes_to_the_pose(bag, n: int, submaps: int) -> None:
    """/tf and /tf_static as the recorder (another process) received them: map -> odom -> base_link ->
    camera composes to /loopy/pose at every frame, /loopy/odometry is the odom -> base_link edge, and every
    submap has a map -> submap_<id> frame."""
    tf: dict = {}
    for msg in iter_bag(bag, {'/tf', '/tf_static'}):
        for t in msg.decode().transforms:
            tf.setdefault((t.header.frame_id, t.child_frame_id), {})[stamp_to_ns(t.header.stamp)] = transform_to_matrix(t)
    (T_bc,) = tf[('base_link', 'camera_color_optical_frame')].values()
    np.testing.assert_allclose(T_bc, OPTICAL_IN_BASE, atol=1e-9)
    pose = {stamp_to_ns(x.decode().header.stamp): pose_stamped_to_matrix(x.decode()) for x in iter_bag(bag, {topics.POSE})}
    odom = {stamp_to_ns(x.decode().header.stamp): x.decode() for x in iter_bag(bag, {topics.ODOMETRY})}
    assert len(pose) == len(tf[('map', 'odom')]) == len(odom) == n
    for stamp, T in pose.items():
        T_ob = tf[('odom', 'base_link')][stamp]
        np.testing.assert_allclose(tf[('map', 'odom')][stamp] @ T_ob @ T_bc, T, atol=1e-6)
        np.testing.assert_allclose(odometry_to_matrix(odom[stamp]), T_ob, atol=1e-9)
        assert odom[stamp].header.frame_id == 'odom' and odom[stamp].child_frame_id == 'base_link'
    np.testing.assert_allclose(tf[('odom', 'base_link')][min(pose)], np.eye(4), atol=1e-9)
    later = [odom[s] for s in sorted(odom)[1:]]
    assert all(np.diag(np.reshape(o.pose.covariance, (6, 6))).min() > 0 for o in later)
    assert any(abs(o.twist.twist.linear.x) + abs(o.twist.twist.linear.y) > 1e-4 for o in later)
    assert {c for p, c in tf if p == 'map'} == {'odom'} | {f'submap_{i}' for i in range(submaps)}


def test_loop_closer_killed_mid_run_is_restarted_and_resumes(tmp_path, ros_env):
    """SIGKILL (no chance to save) once it has completed submaps: the launcher restarts it, it reloads its
    on-disk state, and the rest of the graph never stops."""
    import signal
    import subprocess
    import time

    from conftest import VENV_BIN
    out = tmp_path / 'out'
    proc = subprocess.Popen([str(VENV_BIN / 'loopy-slam'), 'run', '--bag', str(BUNDLED_BAG), '--preset', 'cpu',
                             '--out', str(out), '--duration', '2.5', '--no-finalize',
                             '--domain-id', ros_env['ROS_DOMAIN_ID']],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    state = out / 'loop_closer'
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and len(list(state.glob('submap_*/surface.ply'))) < 2:
        time.sleep(0.5)
    saved_before = len(list(state.glob('submap_*/surface.ply')))
    assert saved_before >= 2, 'the loop closer never completed two submaps'
    pid = json.loads((out / 'logs' / 'pids.json').read_text())['loop_closer_node']
    os.kill(pid, signal.SIGKILL)
    stdout, _ = proc.communicate(timeout=900)
    assert proc.returncode == 0, stdout
    assert 'loop_closer_node exited with code -9; restarting it' in stdout
    m = json.loads((out / 'metrics.json').read_text())
    assert m['respawns'] == {'loop_closer_node': 1}
    assert m['frames_tracked'] == m['frames_in'] == 76
    log = (out / 'logs' / 'loop_closer_node.log').read_text()
    restored = re.search(r'restored (\d+) submaps', log)
    assert restored and int(restored.group(1)) >= saved_before
    assert len(list(state.glob('submap_*/surface.ply'))) > saved_before       # it went on after the restart
