"""loopy-offline end to end on a small generated bag (tiny budgets: this checks the plumbing, not accuracy)."""
import json
import subprocess
import sys

from conftest import run_exe
from loopy_msgs_py.evaluation.trajectory_metrics import read_tum_trajectory
from loopy_msgs_py.frames import OPTICAL_IN_BASE


def test_loopy_offline_writes_trajectory_map_mesh_renders_and_metrics(tmp_path, small_bag):
    out = tmp_path / 'off'
    r = run_exe('loopy-offline', str(small_bag), '--preset', 'cpu', '--out', str(out), '--threads', '1',
                '--max-frames', '12', '--render-every', '10', '--device', 'cpu', '--tracking', 'neural',
                '--set', 'tracking.iters=3', 'mapping.iters=3', 'mapping.first_iters=10', 'refine_iters=10', 'quality_every=4',
                timeout=300)
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics == json.loads(r.stdout)
    assert metrics['frames_tracked'] == 12 and metrics['points'] > 1000 and metrics['track_s_mean'] > 0
    assert metrics['tracking_mode'] == 'neural' and 'ate_rmse_m' in metrics
    header, _, *rows = (out / 'tracking.csv').read_text().splitlines()   # the header, then frame 0 (the start)
    assert header.split(',')[5:9] == ['iterations', 'track_s', 'step_m', 'step_deg']
    assert len(rows) == 11 and all(r.split(',')[5] == '3' for r in rows)  # the solver ran on every later frame
    assert any(float(r.split(',')[7]) > 0 for r in rows)                  # and moved poses from the prior's
    stamps, poses = read_tum_trajectory(out / 'trajectory.txt')
    assert len(stamps) == 12 and abs(poses[0] - OPTICAL_IN_BASE).max() < 1e-9   # the base starts at the identity
    assert {p.name for p in (out / 'renders').iterdir()} == {
        '00000_color.png', '00000_depth.png', '00000_input.png', '00010_color.png', '00010_depth.png',
        '00010_input.png'}
    for name in ('map.ply', 'mesh.ply', 'mapper/finalize.json', 'mapper/model.safetensors'):   # the end of capture ran
        assert (out / name).stat().st_size > 0, name
    assert metrics['psnr_db'] > 0 and metrics['points_after_fusion'] > 0


def test_loopy_offline_rejects_unknown_parameter(tmp_path, small_bag):
    r = run_exe('loopy-offline', str(small_bag), '--out', str(tmp_path), '--set', 'tracking.nope=1', check=False)
    assert r.returncode != 0 and 'unknown parameter tracking.nope' in r.stderr
    r = run_exe('loopy-offline', str(small_bag), '--out', str(tmp_path), '--set', 'tracking_itres=1', check=False)
    assert r.returncode != 0 and 'unknown parameter tracking_itres' in r.stderr


def test_the_pipeline_imports_no_ros():
    """The sessions and their offline driver run where no ROS is installed: importing them loads no rclpy."""
    code = ('import sys, loopy_tracker.offline, loopy_tracker.session, loopy_mapper.mapping_session, '
            'loopy_loop_closer.session, loopy_msgs_py.evaluation.run_score\n'
            'ros = sorted(m for m in sys.modules if m.split(".")[0] in ("rclpy", "rosidl_runtime_py", "rpyutils"))\n'
            'assert not ros, ros')
    subprocess.run([sys.executable, '-c', code], check=True, timeout=120)
