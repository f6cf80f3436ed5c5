"""loopy-slam run: bad arguments, Ctrl-C and SIGTERM, its process group and its latency report (the run that
writes every output is tests/test_graph.py's first second)."""
import json
import signal
import subprocess
import time

import pytest

from conftest import VENV_BIN, run_exe


def test_unknown_preset_and_missing_bag(tmp_path, small_bag):
    r = run_exe('loopy-slam', 'run', '--bag', str(small_bag), '--preset', 'nope', '--out', str(tmp_path),
                check=False)
    assert r.returncode != 0 and "unknown preset 'nope'" in r.stderr
    r = run_exe('loopy-slam', 'run', '--bag', str(tmp_path / 'none'), '--out', str(tmp_path), check=False)
    assert r.returncode != 0 and 'does not exist' in r.stderr


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_stops_every_process_and_still_writes_metrics(tmp_path, ros_env, small_bag, sig):
    out = tmp_path / 'out'
    proc = subprocess.Popen([str(VENV_BIN / 'loopy-slam'), 'run', '--bag', str(small_bag), '--out', str(out),
                             '--rate', '0.05', '--domain-id', ros_env['ROS_DOMAIN_ID']],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 180
    log = out / 'logs' / 'player.log'
    while time.monotonic() < deadline and not (log.exists() and 'readers ready: publishing' in log.read_text()):
        time.sleep(0.2)
    time.sleep(2.0)
    proc.send_signal(sig)
    stdout, _ = proc.communicate(timeout=300)
    assert proc.returncode == 130, stdout
    metrics = json.loads((out / 'metrics.json').read_text())
    assert 0 < metrics['frames_in'] < 24                     # the player reported how far it got
    # the frames tracked before the stop have an image-to-pose latency (the player's send to the tracker's pose)
    assert metrics['frames_tracked'] >= 1 and 0 < metrics['latency_p50_s'] <= metrics['latency_p95_s'] < 30
    ps = subprocess.run(['pgrep', '-f', str(small_bag)], capture_output=True, text=True)
    assert ps.stdout.strip() == '', 'a child process outlived the launcher'


def test_process_group_confines_a_child_before_it_starts(tmp_path):
    import os
    import sys
    from loopy_msgs_py.launcher import ProcessGroup
    cpu = min(os.sched_getaffinity(0))
    group = ProcessGroup(dict(os.environ), tmp_path)
    probe = [sys.executable, '-c', 'import os; print(sorted(os.sched_getaffinity(0)))']
    pinned, free = group.start('pinned', probe, {cpu}), group.start('free', probe)
    assert pinned.proc.wait(30) == 0 and free.proc.wait(30) == 0
    assert (tmp_path / 'pinned.log').read_text().strip() == f'[{cpu}]'
    assert (tmp_path / 'free.log').read_text().strip() == str(sorted(os.sched_getaffinity(0)))
    group.respawn(pinned)
    assert pinned.proc.wait(30) == 0
    assert (tmp_path / 'pinned.log').read_text().split() == [f'[{cpu}]'] * 2


def test_process_group_lowers_a_background_childs_priority(tmp_path):
    """Live, the mapper and the loop closer run below the tracker: their nice level is raised before they
    start, and again when they are respawned."""
    import os
    import sys
    from loopy_msgs_py.launcher import ProcessGroup
    base = os.nice(0)
    group = ProcessGroup(dict(os.environ), tmp_path)
    probe = [sys.executable, '-c', 'import os; print(os.nice(0))']
    low, normal = group.start('low', probe, nice=10), group.start('normal', probe)
    assert low.proc.wait(30) == 0 and normal.proc.wait(30) == 0
    assert int((tmp_path / 'low.log').read_text()) == min(base + 10, 19)
    assert int((tmp_path / 'normal.log').read_text()) == base
    group.respawn(low)
    assert low.proc.wait(30) == 0
    assert [int(v) for v in (tmp_path / 'low.log').read_text().split()] == [min(base + 10, 19)] * 2


def test_pose_latency_pairs_each_pose_with_its_frames_send():
    from loopy_msgs_py.launcher import pose_latency
    sent = [(100, 10.0), (200, 10.5), (300, 11.0), (400, 11.5)]
    posed = [(100, 10.2), (300, 11.4), (999, 12.0)]          # 200 and 400 dropped; 999 never sent (a restart)
    assert pose_latency(sent, posed) == {'latency_p50_s': 0.3, 'latency_p95_s': 0.39}
    assert pose_latency(sent, []) == {}
