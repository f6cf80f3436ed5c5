"""Issue 13 item 3, node faults. ``kill -9`` of the mapper, and separately of the tracker, at frame 150 of a
lockstep run of the bundled bag: the launcher restarts it, it resumes from its checkpoint, and the run completes
with every frame tracked and the ATE within 1 cm of the recorded clean run's (bags/expected); slow, two
300-frame runs of about 7 minutes each. And a mapper frozen for 5 s at a time does not stall a live tracker
(about 50 s). All slow: ``pytest -m slow tests/test_node_respawn.py``."""
import json
import os
import re
import signal
import subprocess
import time

import pytest

from conftest import BUNDLED_BAG, REPO, VENV_BIN
from loopy_msgs_py.evaluation.trajectory_metrics import read_tum_trajectory

EXPECTED = json.loads((REPO / 'bags' / 'expected' / f'{BUNDLED_BAG.name}.json').read_text())
KILL_AT = 150
FRAMES = 300

pytestmark = pytest.mark.timeout(1800)


def run_and_kill(out, node, env):
    """The whole bag in lockstep (no end of capture); SIGKILL ``node`` once the tracker has tracked KILL_AT frames
    (its checkpoint's line count)."""
    proc = subprocess.Popen([str(VENV_BIN / 'loopy-slam'), 'run', '--bag', str(BUNDLED_BAG), '--preset', 'cpu',
                             '--out', str(out), '--no-finalize', '--domain-id', env['ROS_DOMAIN_ID']],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    tracked = out / 'tracker' / 'checkpoint' / 'frames.jsonl'
    deadline = time.monotonic() + 1200
    while time.monotonic() < deadline and proc.poll() is None:
        if tracked.exists() and len(tracked.read_text().splitlines()) >= KILL_AT:
            break
        time.sleep(0.1)
    os.kill(json.loads((out / 'logs' / 'pids.json').read_text())[node], signal.SIGKILL)
    stdout, _ = proc.communicate(timeout=1500)
    assert proc.returncode == 0, stdout[-3000:]
    assert f'{node} exited with code -9; restarting it' in stdout
    return json.loads((out / 'metrics.json').read_text()), (out / 'logs' / f'{node}.log').read_text()


def check_complete(out, m, node):
    assert m['respawns'] == {node: 1}
    assert m['frames_in'] == FRAMES and m['frames_tracked'] >= 0.95 * FRAMES
    stamps, _ = read_tum_trajectory(out / 'trajectory.txt')
    assert len(stamps) == len(set(stamps)) == m['frames_tracked']
    assert m['ate_rmse_m'] <= EXPECTED['ate_rmse_m'] + 0.01, m['ate_rmse_m']
    assert m['loops_accepted'] >= 1


@pytest.mark.slow
def test_mapper_killed_at_frame_150_resumes_from_its_checkpoint(tmp_path, ros_env):
    out = tmp_path / 'run'
    m, log = run_and_kill(out, 'mapper_node', ros_env)
    check_complete(out, m, 'mapper_node')
    assert 'resumed from the checkpoint' in log
    saved = json.loads((out / 'mapper' / 'submaps.json').read_text())
    assert len(saved['submaps']) == m['submaps'] and saved['mapped'] > 50   # every submap, old and new, saved


@pytest.mark.slow
def test_tracker_killed_at_frame_150_resumes_from_its_checkpoint(tmp_path, ros_env):
    out = tmp_path / 'run'
    m, log = run_and_kill(out, 'tracker_node', ros_env)
    check_complete(out, m, 'tracker_node')
    resumed = re.search(r'resumed from the checkpoint in \S+: (\d+) frames', log)
    assert resumed and KILL_AT <= int(resumed.group(1)) <= KILL_AT + 2, log[-3000:]
    assert m['frames_tracked'] == FRAMES                 # the frame in flight at the kill was sent again


@pytest.mark.slow
def test_a_mapper_frozen_for_seconds_at_a_time_does_not_stall_a_live_tracker(tmp_path, ros_env):
    """Live at rate 0.05 (a frame every 0.67 s, slower than the tracker's 0.2 to 0.5 s): from the first frame on,
    the mapper is stopped (SIGSTOP) for 5 s, runs 0.3 s, and so on, so a mapping step takes 5 s and more. The
    tracker never waits for it: it tracks most frames as they come, against the models it has (a tracker that
    waited for each model would track about one frame per freeze). The mapper's own count is read from its
    checkpoint when the bag has ended, before it runs again: after that it is no longer frozen and maps the
    frames it holds until it is stopped (the faster it maps, the more of them: docs/deviations.md 50)."""
    import threading
    out = tmp_path / 'run'
    proc = subprocess.Popen([str(VENV_BIN / 'loopy-slam'), 'run', '--bag', str(BUNDLED_BAG), '--preset', 'cpu',
                             '--out', str(out), '--rate', '0.05', '--duration', '1.5', '--no-finalize',
                             '--no-loop-closure', '--domain-id', ros_env['ROS_DOMAIN_ID']],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    frozen, mapped_while_frozen = [], []

    def freeze():                  # from the first frame on (a frozen mapper would hold up the start's discovery)
        player = out / 'logs' / 'player.log'
        while proc.poll() is None and not (player.exists() and 'readers ready' in player.read_text()):
            time.sleep(0.2)
        if proc.poll() is not None:
            return
        mapper = json.loads((out / 'logs' / 'pids.json').read_text())['mapper_node']
        while proc.poll() is None:
            os.kill(mapper, signal.SIGSTOP)
            frozen.append(time.monotonic())
            time.sleep(5.0)
            if (out / 'player_summary.json').exists():
                session = out / 'mapper' / 'checkpoint' / 'session.json'
                mapped_while_frozen.append(json.loads(session.read_text())['mapped'] if session.exists() else 0)
                os.kill(mapper, signal.SIGCONT)
                return
            os.kill(mapper, signal.SIGCONT)
            time.sleep(0.3)

    thread = threading.Thread(target=freeze)
    thread.start()
    stdout, _ = proc.communicate(timeout=900)
    thread.join()
    assert proc.returncode == 0, stdout[-3000:]
    m = json.loads((out / 'metrics.json').read_text())
    assert len(frozen) >= 3, frozen
    assert m['frames_in'] == 46 and m['frames_tracked'] >= 0.8 * m['frames_in'], m
    assert (out / 'mapper' / 'submaps.json').exists()      # the map is saved on the stop
    # the mapper was the slow one, the tracker went on
    assert mapped_while_frozen and mapped_while_frozen[0] < m['frames_tracked'] / 5, mapped_while_frozen
