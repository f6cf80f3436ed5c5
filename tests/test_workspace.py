"""The workspace builds with colcon and its installed executables run from install/<pkg>/lib/<pkg>/."""
import shutil
from pathlib import Path
import subprocess
import xml.etree.ElementTree as ET

import pytest

from conftest import REPO, VENV_BIN
from loopy_msgs_py.presets import NAMES

PACKAGES = ['loopy_msgs_py', 'loopy_tracker', 'loopy_mapper', 'loopy_loop_closer']


@pytest.mark.parametrize('pkg', PACKAGES)
def test_package_manifest(pkg):
    root = REPO / 'src' / pkg
    xml = ET.parse(root / 'package.xml').getroot()
    assert xml.get('format') == '3' and xml.findtext('name') == pkg
    assert xml.find('export/build_type').text == 'ament_python'
    assert (root / 'resource' / pkg).exists() and (root / 'setup.cfg').exists()
    assert f'$base/lib/{pkg}' in (root / 'setup.cfg').read_text()


def test_colcon_build_and_run_installed_executable(tmp_path, ros_env, small_bag):
    ws = tmp_path / 'ws'
    shutil.copytree(REPO / 'src', ws / 'src')
    shutil.copy(REPO / 'colcon.meta', ws / 'colcon.meta')
    env = dict(ros_env, PATH=f'{VENV_BIN}:{ros_env["PATH"]}')
    r = subprocess.run([str(VENV_BIN / 'colcon'), 'build', '--event-handlers', 'console_direct-'],
                       cwd=ws, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert 'Summary: 4 packages finished' in r.stdout
    for pkg in PACKAGES:
        assert (ws / 'install' / pkg / 'share' / pkg / 'package.xml').exists()
        assert (ws / 'install' / pkg / 'share' / 'ament_index' / 'resource_index' / 'packages' / pkg).exists()
    presets = ws / 'install' / 'loopy_msgs_py' / 'share' / 'loopy_msgs_py' / 'config'
    assert {p.name for p in presets.glob('*.yaml')} == {f'{name}.yaml' for name in NAMES}
    exe = ws / 'install' / 'loopy_msgs_py' / 'lib' / 'loopy_msgs_py' / 'bag_player_node'
    assert exe.exists()
    # what `ros2 run loopy_msgs_py bag_player_node` runs, after sourcing the workspace
    cmd = (f'source {ws}/install/setup.bash && python -c "import loopy_msgs_py; print(loopy_msgs_py.__file__)" && '
           f'{exe} --ros-args -p bag:={small_bag} -p rate:=0.0 -p duration:=0.2')
    r = subprocess.run(['bash', '-c', cmd], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert str(ws / 'install' / 'loopy_msgs_py') in r.stdout.splitlines()[0]   # the installed copy, not src
    assert 'finished: 7 frames published' in r.stdout + r.stderr


def test_tf2_msgs_built_by_setup_is_the_upstream_type(monkeypatch):
    """scripts/build_tf2_msgs.sh generates tf2_msgs from the Jazzy definitions: the type hash real tf2 nodes
    announce for /tf must be ours, or DDS would not match them."""
    import json
    import os
    import sys
    monkeypatch.setenv('AMENT_PREFIX_PATH', os.environ.get('AMENT_PREFIX_PATH') or sys.prefix)
    from ament_index_python.packages import get_package_share_directory
    from tf2_msgs.msg import TFMessage
    from geometry_msgs.msg import TransformStamped
    from rclpy.serialization import deserialize_message, serialize_message
    desc = json.loads((Path(get_package_share_directory('tf2_msgs')) / 'msg' / 'TFMessage.json').read_text())
    (ours,) = [h['hash_string'] for h in desc['type_hashes'] if h['type_name'] == 'tf2_msgs/msg/TFMessage']
    assert ours == 'RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087'
    msg = TFMessage(transforms=[TransformStamped(child_frame_id='base_link')])
    assert deserialize_message(serialize_message(msg), TFMessage).transforms[0].child_frame_id == 'base_link'
