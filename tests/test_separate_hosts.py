"""The tracker on one "host", the mapper and loop closer on another: two network namespaces joined by a veth
pair (addresses on that link only), DDS discovery and traffic over UDP between them, no shared memory. The
graph completes a short bag. Needs root (ip netns), as CI has."""
import json
import os
import subprocess
import time

import pytest

from loopy_msgs_py import topics
from loopy_msgs_py.evaluation.trajectory_metrics import read_tum_trajectory
from loopy_msgs_py.presets import preset_file
from test_dds_processes import start, stop

UDP_ONLY = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com"><profiles>
  <transport_descriptors><transport_descriptor>
    <transport_id>udp</transport_id><type>UDPv4</type>
  </transport_descriptor></transport_descriptors>
  <participant profile_name="udp_only" is_default_profile="true"><rtps>
    <userTransports><transport_id>udp</transport_id></userTransports>
    <useBuiltinTransports>false</useBuiltinTransports>
  </rtps></participant>
</profiles></dds>
"""


def sh(*cmd):
    subprocess.run(cmd, check=True, capture_output=True, text=True)


@pytest.fixture
def two_hosts():
    if os.geteuid() != 0:
        pytest.skip('needs root for ip netns (CI runs as root)')
    tag = str(os.getpid() % 10000)
    robot, station = f'loopy_robot{tag}', f'loopy_station{tag}'
    sh('ip', 'netns', 'add', robot)
    sh('ip', 'netns', 'add', station)
    try:
        sh('ip', 'link', 'add', f'vr{tag}', 'type', 'veth', 'peer', 'name', f'vs{tag}')
        for ns, dev, addr in ((robot, f'vr{tag}', '10.77.0.1/24'), (station, f'vs{tag}', '10.77.0.2/24')):
            sh('ip', 'link', 'set', dev, 'netns', ns)
            sh('ip', 'netns', 'exec', ns, 'ip', 'addr', 'add', addr, 'dev', dev)
            sh('ip', 'netns', 'exec', ns, 'ip', 'link', 'set', dev, 'up', 'multicast', 'on')
            sh('ip', 'netns', 'exec', ns, 'ip', 'link', 'set', 'lo', 'up')
            sh('ip', 'netns', 'exec', ns, 'ip', 'route', 'add', '224.0.0.0/4', 'dev', dev)
        yield robot, station
    finally:
        for ns in (robot, station):
            subprocess.run(['ip', 'netns', 'del', ns], capture_output=True)


def test_tracker_and_mapper_on_separate_hosts(tmp_path, ros_env, small_bag, two_hosts):
    robot, station = two_hosts
    profile = tmp_path / 'udp_only.xml'
    profile.write_text(UDP_ONLY)
    env = dict(ros_env, ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET', FASTRTPS_DEFAULT_PROFILES_FILE=str(profile),
               FASTDDS_DEFAULT_PROFILES_FILE=str(profile))
    args = ['--params-file', str(preset_file('cpu')), '-p', 'input_qos:=reliable', '-p', f'output_dir:={tmp_path}']

    def on(ns, name, *extra):
        return start(name, *args, *extra, env=env, log=tmp_path / f'{name}.log', netns=ns)
    nodes = {'tracker_node': on(robot, 'tracker_node', '-p', 'lockstep:=true'),
             'mapper_node': on(station, 'mapper_node'),
             'loop_closer_node': on(station, 'loop_closer_node')}
    waits = [f'{topics.COLOR_IMAGE}=3', f'{topics.TRACKED_FRAMES}=2']
    player = start('bag_player_node', '-p', f'bag:={small_bag}', '-p', 'rate:=0.0', '-p', 'lockstep:=true',
                   '-p', f'wait_for:={json.dumps(waits)}', env=env, log=tmp_path / 'player.log', netns=robot)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and player.poll() is None:
        assert all(p.poll() is None for p in nodes.values()), 'a node died (its log is under tmp_path)'
        time.sleep(0.5)
    assert player.returncode == 0, (tmp_path / 'player.log').read_text()
    time.sleep(1.0)
    for name, proc in nodes.items():
        stop(proc, timeout=120)
    n = len(read_tum_trajectory(tmp_path / 'tracker' / 'trajectory.txt')[0])
    saved = json.loads((tmp_path / 'mapper' / 'submaps.json').read_text())
    assert n == saved['frames'] == 24                  # every frame tracked on the robot, mapped on the station
    assert ', 0 frames without a pose' in (tmp_path / 'mapper_node.log').read_text()
