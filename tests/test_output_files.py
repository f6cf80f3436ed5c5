"""A full disk or a read-only directory: every output writer raises OSError instead of leaving a truncated file
that claims success (Open3D and OpenCV do), the old file stays whole, and a node reports it once."""
import json
import os
import signal
import subprocess
import time

import numpy as np
import open3d as o3d
import pytest

from loopy_msgs_py import topics
from loopy_msgs_py.output_files import WriteFailures, write_image, write_point_cloud, write_text, write_triangle_mesh
from loopy_msgs_py.presets import preset_file
from test_dds_processes import start


@pytest.fixture
def small_tmpfs(tmp_path):
    """A 64 kB tmpfs (mounting needs root: skipped without it), unmounted afterwards."""
    mnt = tmp_path / 'tmpfs'
    mnt.mkdir()
    if subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=64k', 'tmpfs', str(mnt)], capture_output=True).returncode:
        pytest.skip('cannot mount a tmpfs here (needs root)')
    yield mnt
    subprocess.run(['umount', '-l', str(mnt)], check=True)


def fill(directory):
    fd = os.open(directory / 'filler', os.O_WRONLY | os.O_CREAT)
    try:
        while os.write(fd, b'\0' * 4096):
            pass
    except OSError:
        pass
    finally:
        os.close(fd)


def cloud(n):
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).random((n, 3))))


def test_writers_raise_on_a_full_disk_and_keep_the_old_file(small_tmpfs):
    write_point_cloud(small_tmpfs / 'map.ply', cloud(100))
    fill(small_tmpfs)
    with pytest.raises(OSError, match='map.ply'):
        write_point_cloud(small_tmpfs / 'map.ply', cloud(5000))         # Open3D itself reports success here
    assert len(o3d.io.read_point_cloud(str(small_tmpfs / 'map.ply')).points) == 100
    mesh = o3d.geometry.TriangleMesh.create_sphere(resolution=40)
    with pytest.raises(OSError):
        write_triangle_mesh(small_tmpfs / 'mesh.ply', mesh)
    with pytest.raises(OSError):
        write_image(small_tmpfs / 'render.png', np.random.default_rng(0).integers(0, 255, (240, 320, 3), np.uint8))
    with pytest.raises(OSError):
        write_text(small_tmpfs / 'stats.json', json.dumps(list(range(20000))))
    assert sorted(p.name for p in small_tmpfs.iterdir()) == ['filler', 'map.ply']     # no partial file left
    logged = []
    writes = WriteFailures(logged.append)
    for _ in range(3):
        assert not writes.attempt('the map', write_point_cloud, small_tmpfs / 'map.ply', cloud(5000))
    assert len(logged) == 1 and 'could not write the map' in logged[0] and 'keeps running' in logged[0]
    assert writes.count['the map'] == 3


def test_a_read_only_directory_is_an_error_and_leaves_the_old_file(small_tmpfs):
    write_point_cloud(small_tmpfs / 'map.ply', cloud(100))
    subprocess.run(['mount', '-o', 'remount,ro', str(small_tmpfs)], check=True)
    for write in (lambda: write_point_cloud(small_tmpfs / 'map.ply', cloud(200)),
                  lambda: write_image(small_tmpfs / 'render.png', np.zeros((8, 8, 3), np.uint8))):
        with pytest.raises(OSError, match='Read-only file system'):
            write()
    assert len(o3d.io.read_point_cloud(str(small_tmpfs / 'map.ply')).points) == 100


def test_graph_on_a_full_disk_logs_one_error_per_output_and_tracks_every_frame(small_tmpfs, ros_env, small_bag,
                                                                                tmp_path):
    """The tracker, mapper and loop closer write into a full output directory: each says once what it could
    not save, none stops, every frame is tracked, and each exits cleanly on SIGTERM."""
    fill(small_tmpfs)
    logs = tmp_path / 'logs'
    logs.mkdir()
    common = ['--params-file', str(preset_file('cpu')), '-p', f'output_dir:={small_tmpfs}', '-p', 'input_qos:=reliable']
    procs = {exe: start(exe, *common, *extra, env=ros_env, log=logs / f'{exe}.log') for exe, extra in (
        ('tracker_node', ['-p', 'lockstep:=true', '-p', 'model_timeout:=2.0']),
        ('mapper_node', ['-p', 'mapping_first_iters:=5', '-p', 'mapping_iters:=5']), ('loop_closer_node', []))}
    player = start('bag_player_node', '-p', f'bag:={small_bag}', '-p', 'lockstep:=true',
                   '-p', f'wait_for:={json.dumps([f"{topics.COLOR_IMAGE}=3", f"{topics.TRACKED_FRAMES}=2"])}',
                   env=ros_env, log=logs / 'player.log')
    assert player.wait(timeout=300) == 0, (logs / 'player.log').read_text()[-2000:]
    time.sleep(2.0)
    for exe, proc in procs.items():
        assert proc.poll() is None, f'{exe} stopped on a full disk:\n' + (logs / f'{exe}.log').read_text()[-3000:]
        proc.send_signal(signal.SIGTERM)
    for exe, proc in procs.items():
        assert proc.wait(timeout=120) == 0, (logs / f'{exe}.log').read_text()[-3000:]
    text = {exe: (logs / f'{exe}.log').read_text() for exe in procs}
    assert '24 frames tracked' in text['tracker_node'], text['tracker_node'][-2000:]
    for exe, what in (('tracker_node', 'the trajectory'), ('mapper_node', 'the map'),
                      ('loop_closer_node', 'the loop-closure state')):
        errors = [line for line in text[exe].splitlines() if f'could not write {what}' in line]
        assert len(errors) == 1 and 'No space left on device' in errors[0], (exe, text[exe][-3000:])
        assert 'Traceback' not in text[exe], text[exe][-3000:]
