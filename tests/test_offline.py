"""loopy-offline end to end on a small generated bag (tiny budgets: this checks the plumbing, not accuracy)."""
import json

from conftest import run_exe
from loopy_msgs_py.evaluation.trajectory_metrics import read_tum_trajectory


def test_loopy_offline_writes_trajectory_renders_and_metrics(tmp_path, small_bag):
    out = tmp_path / 'off'
    r = run_exe('loopy-offline', str(small_bag), '--preset', 'cpu', '--out', str(out), '--threads', '1',
                '--max-frames', '12', '--render-every', '10', '--device', 'cpu', '--tracking', 'neural',
                '--set', 'tracking.iters=3', 'mapping.iters=3', 'mapping.first_iters=10', timeout=300)
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics == json.loads(r.stdout)
    assert metrics['frames'] == 12 and metrics['points'] > 1000 and metrics['track_s_mean'] > 0
    assert metrics['tracking_mode'] == 'neural' and metrics['frames_fallback'] < 11 and 'ate_rmse_m' in metrics
    stamps, poses = read_tum_trajectory(out / 'trajectory.txt')
    assert len(stamps) == 12 and abs(poses[0] - __import__('numpy').eye(4)).max() < 1e-9   # starts at identity
    assert {p.name for p in (out / 'renders').iterdir()} == {
        '00000_color.png', '00000_depth.png', '00000_input.png', '00010_color.png', '00010_depth.png',
        '00010_input.png'}


def test_loopy_offline_rejects_unknown_parameter(tmp_path, small_bag):
    r = run_exe('loopy-offline', str(small_bag), '--out', str(tmp_path), '--set', 'tracking.nope=1', check=False)
    assert r.returncode != 0 and 'unknown parameter tracking.nope' in r.stderr
