"""One SLAM, two drivers: loopy-offline (the sessions in one process) and the DDS graph (loopy-slam run,
lockstep) give the same trajectory on the same frames."""
import json

import numpy as np
import pytest

from conftest import BUNDLED_BAG, next_domain_id, run_exe
from loopy_msgs_py.evaluation.trajectory_metrics import read_tum_trajectory
from loopy_msgs_py.process_env import ros_environment

pytestmark = pytest.mark.timeout(1200)
FRAMES = 100
DDS_ONLY_KEYS = {'nodes_run', 'nodes_missing', 'processes', 'respawns', 'topics_recorded'}


def test_offline_and_the_graph_agree_within_a_millimetre_per_pose(tmp_path):
    flags = ('--preset', 'cpu', '--no-loop-closure', '--no-finalize')
    env = ros_environment(next_domain_id(), tmp_path / 'roslog')
    # frames 0..99 lie 0 to 3.3 s after the bag's first
    run_exe('loopy-slam', 'run', '--bag', str(BUNDLED_BAG), '--out', str(tmp_path / 'dds'), *flags,
            '--duration', f'{(FRAMES - 0.5) / 30:.3f}', '--domain-id', env['ROS_DOMAIN_ID'], env=env, timeout=900)
    run_exe('loopy-offline', str(BUNDLED_BAG), '--out', str(tmp_path / 'offline'), *flags, '--threads', '1',
            '--max-frames', str(FRAMES), '--render-every', '0', '--device', 'cpu', timeout=900)
    (s_dds, p_dds), (s_off, p_off) = (read_tum_trajectory(tmp_path / d / 'trajectory.txt') for d in ('dds', 'offline'))
    assert len(s_dds) == len(s_off) == FRAMES and np.allclose(s_dds, s_off, atol=1e-6)
    gap = np.linalg.norm(p_dds[:, :3, 3] - p_off[:, :3, 3], axis=1)
    assert gap.max() <= 1e-3, f'frame {gap.argmax()} differs by {gap.max() * 1000:.2f} mm'
    m_dds, m_off = (json.loads((tmp_path / d / 'metrics.json').read_text()) for d in ('dds', 'offline'))
    assert set(m_dds) - DDS_ONLY_KEYS <= set(m_off), 'loopy-offline writes every key of loopy-slam run'
    assert m_dds['submaps'] == m_off['submaps']
