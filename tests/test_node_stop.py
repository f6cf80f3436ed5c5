"""Nothing lost on a stop: SIGTERM to any node alone, mid-run, writes what that process holds (the tracker's
trajectory, the mapper's map, submaps and decoders, the loop closer's state), and it exits cleanly."""
import json
import signal
import time

from loopy_msgs_py import topics
from loopy_msgs_py.evaluation.trajectory_metrics import read_tum_trajectory
from loopy_msgs_py.presets import preset_file
from test_dds_processes import start


def wait_for(path, text, timeout=180):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not (path.exists() and text in path.read_text()):
        time.sleep(0.2)
    return path.exists() and text in path.read_text()


def test_sigterm_to_each_node_mid_run_saves_what_it_holds(tmp_path, ros_env, small_bag):
    common = ['--params-file', str(preset_file('cpu')), '-p', f'output_dir:={tmp_path}', '-p', 'input_qos:=reliable']
    procs = {exe: start(exe, *common, *extra, env=ros_env, log=tmp_path / f'{exe}.log') for exe, extra in (
        ('tracker_node', ['-p', 'lockstep:=true', '-p', 'model_timeout:=2.0']),
        ('mapper_node', ['-p', 'mapping_first_iters:=5', '-p', 'mapping_iters:=5']), ('loop_closer_node', []))}
    player = start('bag_player_node', '-p', f'bag:={small_bag}', '-p', 'lockstep:=true', '-p', 'progress_every:=1',
                   '-p', f'wait_for:={json.dumps([f"{topics.COLOR_IMAGE}=3", f"{topics.TRACKED_FRAMES}=2"])}', env=ros_env,
                   log=tmp_path / 'player.log')
    assert wait_for(tmp_path / 'player.log', 'frame 12/24'), (tmp_path / 'player.log').read_text()[-2000:]
    # the mapper first, in the middle of the stream: the tracker and the loop closer go on without it
    mapper = procs.pop('mapper_node')
    mapper.send_signal(signal.SIGTERM)
    assert mapper.wait(timeout=120) == 0, (tmp_path / 'mapper_node.log').read_text()[-3000:]
    saved = tmp_path / 'mapper'
    for name in ('map.ply', 'submaps.json', 'decoders.safetensors', 'submap_000.safetensors', 'trajectory.txt'):
        assert (saved / name).stat().st_size > 0, name
    assert len(read_tum_trajectory(saved / 'trajectory.txt')[0]) >= 10
    assert player.wait(timeout=300) == 0
    for exe, proc in procs.items():
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=120) == 0, (tmp_path / f'{exe}.log').read_text()[-3000:]
    stamps, _ = read_tum_trajectory(tmp_path / 'tracker' / 'trajectory.txt')
    assert len(stamps) == 24                      # every frame, those after the mapper stopped too
    assert (tmp_path / 'loop_closer' / 'submap_000' / 'surface.ply').stat().st_size > 0   # the last submap, completed
