"""Regression on the bundled loop bag and the shipped real slice, guarded by the figures measured and recorded
in bags/expected/synthetic_room_loop.json and tum_fr1_rpy_300.json.

Default set: the first 100 frames without loop closure, through the DDS graph (bag in, bag out, lockstep) and
through loopy-offline (the sessions in one process): the two drivers agree within a millimetre per pose, and
the ATE holds; and the real slice's 300 frames through the graph with loop closure. Slow set (``-m slow``,
about an hour): all 300 frames with loop closure and the end of capture through both drivers, without loop
closure through the graph, and two 3-second graph runs that must repeat.
"""
import json

import numpy as np
import pytest

from conftest import BUNDLED_BAG, REAL_BAG, REPO, next_domain_id, recorded_submap_ids, run_exe
from loopy_msgs_py import topics
from loopy_msgs_py.bags.bag_io import bag_topics
from loopy_msgs_py.evaluation.trajectory_metrics import read_tum_trajectory
from loopy_msgs_py.process_env import ros_environment

pytestmark = pytest.mark.timeout(3600)       # a test may include a 20-minute graph run
EXPECTED = json.loads((REPO / 'bags' / 'expected' / f'{BUNDLED_BAG.name}.json').read_text())
FRAMES = 300
DDS_ONLY_KEYS = {'nodes_run', 'nodes_missing', 'processes', 'respawns', 'topics_recorded', 'latency_p50_s',
                 'latency_p95_s'}


def run_graph(tmp_path_factory, name, *extra, bag=BUNDLED_BAG, preset='cpu'):
    out = tmp_path_factory.mktemp(name)
    env = ros_environment(next_domain_id(), out / 'roslog')
    run_exe('loopy-slam', 'run', '--bag', str(bag), '--preset', str(preset), '--out', str(out / 'run'),
            '--domain-id', env['ROS_DOMAIN_ID'], *extra, env=env, timeout=2400)
    return out / 'run', json.loads((out / 'run' / 'metrics.json').read_text())


def run_offline(tmp_path_factory, name, *extra):
    out = tmp_path_factory.mktemp(name) / 'run'
    # one thread, as the graph pins its tracker (deviation 15): Open3D's parallel sums would not repeat, and on
    # 2 threads two runs gave ATE 2.88 and 4.02 cm; on one, two runs agree to the bit (2.49 cm, as the graph)
    run_exe('loopy-offline', str(BUNDLED_BAG), '--preset', 'cpu', '--out', str(out), '--deterministic',
            '--render-every', '0', '--device', 'cpu', '--threads', '1', *extra, timeout=2400)
    return out, json.loads((out / 'metrics.json').read_text())


def check_trajectory(out, m, expected=EXPECTED):
    """Every frame tracked, loops found and closed, the ATE and the scale hold, every submap mapped often."""
    assert m['frames_in'] == FRAMES and m['frames_tracked'] == FRAMES and m['frames_dropped'] == 0
    assert m['loops_detected'] >= 1 and m['loops_accepted'] >= 1 and m['pgo_runs'] >= 1
    assert m['ate_rmse_m'] <= expected['ate_rmse_m'] + expected['tolerance_m']
    assert abs(m['sim3_scale'] - 1) <= expected['sim3_scale_tolerance']
    check_keyframe_windows(json.loads((out / 'mapper' / 'submaps.json').read_text())['submaps'])


def check_graph_run(out, m, expected=EXPECTED):
    """The nodes ran as distinct processes, the expected topics flowed into the output bag, the ATE holds."""
    check_trajectory(out, m, expected)
    assert m['nodes_missing'] == [] and len(set(m['processes'].values())) == len(m['processes']) == 5
    rec = bag_topics(out / 'output.mcap')
    for topic in (topics.POSE, topics.ODOMETRY, topics.TRACKED_FRAMES):
        assert rec[topic][1] == FRAMES, topic
    for topic in (topics.PATH, topics.KEYFRAMES, topics.ACTIVE_SUBMAP_MODEL, topics.ACTIVE_SUBMAP_DECODERS,
                  topics.MAP_CLOUD, topics.SUBMAP_CLOUDS, topics.CORRECTIONS, topics.LOOP_MARKERS, topics.LOOP_STATUS):
        assert rec.get(topic, ('', 0))[1] > 0, topic
    assert m['submaps'] == len(recorded_submap_ids(out / 'output.mcap'))


def check_keyframe_windows(submaps):
    """Every submap gets its local keyframes: the mapping window grows past {global keyframe, current frame}
    (a schedule that counted keyframes by global frame index left most submaps at 2)."""
    long = [s for s in submaps if len(s['windows']) >= 3]
    assert long, 'no submap was mapped three times'
    for s in long:
        assert s['local_keyframes'] >= 2 and max(s['windows']) >= 3, s


def check_end_of_capture(out, m, expected=EXPECTED):
    assert (out / 'mesh.ply').exists()
    assert m['points_after_fusion'] < m['points_before_fusion']          # submaps overlap: fusion removes points
    assert m['psnr_db'] > m['psnr_db_before_refinement']                 # refinement helps the held-back renders
    assert m['held_back_views'] > 0 and m['psnr_db_mapped'] > 0
    assert m['model_bytes'] > 0 and 0 < m['ssim'] <= 1
    assert m['f1_1cm'] >= expected['f1_1cm'] - expected['f1_tolerance']
    assert m['f1_1cm_culled'] >= expected['f1_1cm_culled'] - expected['f1_tolerance']
    assert m['f1_1cm_culled'] > m['f1_1cm']                              # the unseen GT surfaces are culled
    assert m['depth_l1_m'] <= expected['depth_l1_m'] + expected['depth_l1_tolerance_m']
    assert m['psnr_db'] >= expected['psnr_db'] - expected['psnr_tolerance_db']
    assert m['render_depth_l1_m'] <= expected['render_depth_l1_m'] + expected['render_depth_l1_tolerance_m']


def check_no_loop_closure(with_lc, no_lc, expected=EXPECTED):
    assert no_lc['loops_detected'] == 0 and 'loop_closer_node' not in no_lc.get('processes', {})
    assert no_lc['ate_rmse_m'] <= expected['ate_rmse_m_no_lc'] + expected['tolerance_m']
    assert with_lc['ate_rmse_m'] <= 0.7 * no_lc['ate_rmse_m']           # loop closure cuts the drift by >= 30 %


@pytest.fixture(scope='module')
def with_lc(tmp_path_factory):
    return run_graph(tmp_path_factory, 'lc')


@pytest.fixture(scope='module')
def no_lc(tmp_path_factory):
    return run_graph(tmp_path_factory, 'nolc', '--no-loop-closure', '--no-finalize')


def test_first_100_frames_through_both_drivers(tmp_path_factory):
    """Bag in, bag out, and issue 14's check: loopy-offline and the graph (lockstep, one torch thread per
    process as the nodes) write the same trajectory, within 1 mm per pose, and the same metrics keys."""
    n, flags = 100, ('--no-loop-closure', '--no-finalize')
    dds, m_dds = run_graph(tmp_path_factory, 'first100_dds', *flags, '--duration', f'{(n - 0.5) / 30:.3f}')
    off, m_off = run_offline(tmp_path_factory, 'first100_offline', *flags, '--max-frames', str(n))
    (s_dds, p_dds), (s_off, p_off) = read_tum_trajectory(dds / 'trajectory.txt'), read_tum_trajectory(off / 'trajectory.txt')
    assert len(s_dds) == len(s_off) == n and np.allclose(s_dds, s_off, atol=1e-6)
    gap = np.linalg.norm(p_dds[:, :3, 3] - p_off[:, :3, 3], axis=1)
    assert gap.max() <= 1e-3, f'frame {gap.argmax()} differs by {gap.max() * 1000:.2f} mm'
    assert set(m_dds) - DDS_ONLY_KEYS <= set(m_off), 'loopy-offline writes every key of loopy-slam run'
    assert m_dds['frames_tracked'] == n and m_dds['frames_dropped'] == 0 and m_dds['submaps'] == m_off['submaps']
    rec = bag_topics(dds / 'output.mcap')
    for topic in (topics.POSE, topics.ODOMETRY, topics.TRACKED_FRAMES):
        assert rec[topic][1] == n, topic
    for topic in (topics.PATH, topics.KEYFRAMES, topics.ACTIVE_SUBMAP_MODEL, topics.MAP_CLOUD):
        assert rec.get(topic, ('', 0))[1] > 0, topic
    assert m_dds['ate_rmse_m'] <= EXPECTED['ate_rmse_m_first_100_no_lc'] + EXPECTED['first_100_tolerance_m']
    assert abs(m_dds['sim3_scale'] - 1) <= EXPECTED['sim3_scale_tolerance']


def test_real_kinect_slice_through_the_graph(tmp_path_factory):
    """Real data in every clone: the shipped 300 frames of TUM fr1/rpy (bags/README.md), the whole graph in
    lockstep with loop closure, no end of capture (about 2 minutes). Every frame tracked, loops closed, and the
    ATE within 1 cm of the recorded figure (two runs here: 3.326 and 3.326 cm)."""
    expected = json.loads((REPO / 'bags' / 'expected' / f'{REAL_BAG.name}.json').read_text())
    _, m = run_graph(tmp_path_factory, 'real', '--no-finalize', bag=REAL_BAG)
    assert m['frames_in'] == m['frames_tracked'] == expected['frames'] and m['frames_lost'] == 0, m
    assert m['loops_accepted'] >= 1, m
    assert m['ate_rmse_m'] <= expected['ate_rmse_m'] + expected['tolerance_m'], m['ate_rmse_m']


def bag_with_wheel_odometry(src, out, frames: int, rng) -> None:
    """The first ``frames`` frames of ``src`` plus /wheel/odom: the base's ground-truth motion (through the
    default extrinsic) with a random walk of 1 mm and 0.05 deg per frame, as a drifting wheel odometry."""
    from scipy.spatial.transform import Rotation
    from loopy_msgs_py.bags.bag_io import BagWriter, iter_bag
    from loopy_msgs_py.conversions.pose import matrix_to_odometry, ns_to_stamp, pose_stamped_to_matrix
    from loopy_msgs_py.frames import OPTICAL_IN_BASE
    stamps = sorted({m.stamp_ns for m in iter_bag(src, {topics.COLOR_INFO})})[:frames]
    T_cb = np.linalg.inv(OPTICAL_IN_BASE)
    odom, prev_gt = None, None
    with BagWriter(out) as bag:
        for m in iter_bag(src):
            if m.stamp_ns > stamps[-1]:
                break
            bag.write_raw(m.topic, m.msgtype, m.data, m.stamp_ns)
            if m.topic != topics.GROUND_TRUTH_POSE:
                continue
            gt = pose_stamped_to_matrix(m.decode()) @ T_cb                  # the base's true pose
            if odom is None:
                odom = np.eye(4)
            else:
                noise = np.eye(4)
                noise[:3, :3] = Rotation.from_rotvec(rng.normal(0, np.radians(0.05), 3)).as_matrix()
                noise[:3, 3] = rng.normal(0, 0.001, 3)
                odom = odom @ np.linalg.inv(prev_gt) @ gt @ noise
            prev_gt = gt
            bag.write('/wheel/odom', matrix_to_odometry(odom, ns_to_stamp(m.stamp_ns), 'wheel_odom', 'base_link'),
                      m.stamp_ns)


@pytest.mark.slow
def test_external_odometry_drives_the_tracker(tmp_path_factory):
    """Issue 12.3: with a drifting wheel odometry on ``odom_topic`` as the motion prior, the graph's ATE over
    the first 100 frames is no worse than without it (the measured first-100 figure)."""
    work = tmp_path_factory.mktemp('wheel_odometry')
    n = 100
    bag_with_wheel_odometry(BUNDLED_BAG, work / 'bag.mcap', n, np.random.default_rng(0))
    preset = work / 'cpu_with_odometry.yaml'
    preset.write_text((REPO / 'src/loopy_msgs_py/loopy_msgs_py/config/presets/cpu.yaml').read_text() +
                      '\ntracker:\n  ros__parameters:\n    odom_topic: /wheel/odom\n')
    out, m = run_graph(tmp_path_factory, 'wheel_odometry_run', '--no-loop-closure', '--no-finalize',
                       bag=work / 'bag.mcap', preset=preset)
    assert m['frames_tracked'] == n and m['external_odometry_frames'] >= n - 5    # the prior came from it
    assert m['ate_rmse_m'] <= EXPECTED['ate_rmse_m_first_100_no_lc'], m['ate_rmse_m']


@pytest.fixture(scope='module')
def offline_lc(tmp_path_factory):
    return run_offline(tmp_path_factory, 'offline_lc')


@pytest.mark.slow
def test_offline_trajectory_and_loop_closure(offline_lc):
    check_trajectory(*offline_lc)


@pytest.mark.slow
def test_offline_end_of_capture_mesh_and_renders(offline_lc):
    check_end_of_capture(*offline_lc)


@pytest.mark.slow
def test_graph_output_bag_and_ate(with_lc):
    check_graph_run(*with_lc)


@pytest.mark.slow
def test_end_of_capture_mesh_and_renders(with_lc):
    check_end_of_capture(*with_lc)


@pytest.mark.slow
def test_loop_closure_cuts_the_drift(with_lc, no_lc):
    check_no_loop_closure(with_lc[1], no_lc[1])


@pytest.mark.slow
def test_the_two_drivers_agree_with_loop_closure(with_lc, offline_lc):
    """issue 14: with loop closure on all 300 frames, the graph's and loopy-offline's ATEs agree."""
    assert abs(with_lc[1]['ate_rmse_m'] - offline_lc[1]['ate_rmse_m']) <= EXPECTED['tolerance_m']


@pytest.mark.slow
def test_a_second_run_reproduces_the_ate(tmp_path_factory):
    """Two lockstep runs of the bag's first 3 s (90 frames, enough to span submaps and mapping) agree."""
    slice_ = ('--no-loop-closure', '--no-finalize', '--duration', '3')
    (_, first), (_, second) = (run_graph(tmp_path_factory, name, *slice_) for name in ('repeat_a', 'repeat_b'))
    assert first['frames_tracked'] == second['frames_tracked'] >= 85 and first['submaps'] >= 3
    assert abs(second['ate_rmse_m'] - first['ate_rmse_m']) <= EXPECTED['repeat_tolerance_m']
