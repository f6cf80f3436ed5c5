"""Bag-in/bag-out regression on the bundled loop bag: the whole graph in lockstep, guarded by the figures
measured and recorded in bags/expected/synthetic_room_loop.json."""
import json

import pytest

from conftest import BUNDLED_BAG, REPO, next_domain_id, run_exe
from loopy_msgs_py import topics
from loopy_msgs_py.bags.bag_io import bag_topics
from loopy_msgs_py.process_env import ros_environment

pytestmark = pytest.mark.timeout(3600)       # each test may include a 20-minute graph run
EXPECTED = json.loads((REPO / 'bags' / 'expected' / f'{BUNDLED_BAG.name}.json').read_text())
FRAMES = 300


def run_graph(tmp_path_factory, name, *extra):
    out = tmp_path_factory.mktemp(name)
    env = ros_environment(next_domain_id(), out / 'roslog')
    run_exe('loopy-slam', 'run', '--bag', str(BUNDLED_BAG), '--preset', 'cpu', '--out', str(out / 'run'),
            '--domain-id', env['ROS_DOMAIN_ID'], *extra, env=env, timeout=2400)
    return out / 'run', json.loads((out / 'run' / 'metrics.json').read_text())


@pytest.fixture(scope='module')
def with_lc(tmp_path_factory):
    return run_graph(tmp_path_factory, 'lc')


def test_graph_output_bag_and_ate(with_lc):
    out, m = with_lc
    assert m['frames_in'] == FRAMES and m['frames_tracked'] == FRAMES
    assert m['nodes_missing'] == [] and len(set(m['processes'].values())) == len(m['processes']) == 5
    rec = bag_topics(out / 'output.mcap')
    for topic in (topics.POSE, topics.ODOMETRY, topics.TRACKED_FRAMES):
        assert rec[topic][1] == FRAMES, topic
    for topic in (topics.PATH, topics.KEYFRAMES, topics.ACTIVE_SUBMAP_MODEL, topics.ACTIVE_SUBMAP_DECODERS,
                  topics.MAP_CLOUD, topics.SUBMAP_CLOUDS, topics.CORRECTIONS, topics.LOOP_MARKERS, topics.LOOP_STATUS):
        assert rec.get(topic, ('', 0))[1] > 0, topic
    assert m['submaps'] == rec[topics.KEYFRAMES][1]
    assert m['ate_rmse_m'] <= EXPECTED['ate_rmse_m'] + EXPECTED['tolerance_m']


def test_end_of_capture_mesh_and_renders(with_lc):
    out, m = with_lc
    assert (out / 'mesh.ply').exists()
    assert m['points_after_fusion'] < m['points_before_fusion']          # submaps overlap: fusion removes points
    assert m['model_bytes'] > 0 and 0 < m['ssim'] <= 1
    assert m['f1_1cm'] >= EXPECTED['f1_1cm'] - EXPECTED['f1_tolerance']
    assert m['depth_l1_m'] <= EXPECTED['depth_l1_m'] + EXPECTED['depth_l1_tolerance_m']
    assert m['psnr_db'] >= EXPECTED['psnr_db'] - EXPECTED['psnr_tolerance_db']


def test_loop_closure_detects_accepts_and_cuts_the_drift(tmp_path_factory, with_lc):
    _, m = with_lc
    assert m['loops_detected'] >= 1 and m['loops_accepted'] >= 1 and m['pgo_runs'] >= 1
    _, no_lc = run_graph(tmp_path_factory, 'nolc', '--no-loop-closure', '--no-finalize')
    assert no_lc['loops_detected'] == 0 and 'loop_closer_node' not in no_lc['processes']
    assert no_lc['ate_rmse_m'] <= EXPECTED['ate_rmse_m_no_lc'] + EXPECTED['tolerance_m']
    assert m['ate_rmse_m'] <= 0.7 * no_lc['ate_rmse_m']


def test_a_second_run_reproduces_the_ate(tmp_path_factory, with_lc):
    _, first = with_lc
    _, second = run_graph(tmp_path_factory, 'repeat', '--no-finalize')
    assert abs(second['ate_rmse_m'] - first['ate_rmse_m']) <= EXPECTED['repeat_tolerance_m']
