"""The whole graph on real Kinect data: the team's TUM fr1/rpy copy (../shared/data, not in a user's clone),
converted with loopy-bag convert and run in lockstep with the cpu preset, guarded by the figures in
bags/expected/tum_fr1_rpy_qvga.json. About 15 minutes on 2 cores: marked slow (python -m pytest -m slow)."""
import json

import pytest

from conftest import REPO, next_domain_id, run_exe
from loopy_msgs_py.process_env import ros_environment

FR1 = REPO.parent / 'shared' / 'data' / 'tum_fr1_rpy_qvga'
EXPECTED_FILE = REPO / 'bags' / 'expected' / 'tum_fr1_rpy_qvga.json'

pytestmark = [pytest.mark.slow, pytest.mark.timeout(3600),
              pytest.mark.skipif(not FR1.exists(), reason=f'{FR1} is absent (the team\'s shared data, not in a clone)')]


def test_graph_on_fr1_rpy_holds_its_expected_ate(tmp_path):
    expected = json.loads(EXPECTED_FILE.read_text())
    bag = tmp_path / 'fr1_rpy'
    run_exe('loopy-bag', 'convert', str(FR1), str(bag), timeout=600)
    env = ros_environment(next_domain_id(), tmp_path / 'roslog')
    out = tmp_path / 'run'
    run_exe('loopy-slam', 'run', '--bag', str(bag), '--preset', 'cpu', '--out', str(out), '--no-finalize',
            '--domain-id', env['ROS_DOMAIN_ID'], env=env, timeout=3000)
    m = json.loads((out / 'metrics.json').read_text())
    assert m['frames_tracked'] == m['frames_in'] == expected['frames']
    assert m['ate_rmse_m'] <= expected['ate_rmse_m'] + expected['tolerance_m']
