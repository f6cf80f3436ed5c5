import xml.etree.ElementTree as ET

import pytest

from loopy_msgs_py import topics
from loopy_msgs_py.process_env import fastdds_profile_path, ros_environment


def test_environment_sets_profile_domain_and_logs(tmp_path):
    env = ros_environment(42, tmp_path, base={'PATH': '/usr/bin'})
    assert env['ROS_DOMAIN_ID'] == '42' and env['ROS_LOG_DIR'] == str(tmp_path)
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(fastdds_profile_path())
    assert env['RMW_IMPLEMENTATION'] == 'rmw_fastrtps_cpp'
    assert env['OMP_NUM_THREADS'] == '1'
    assert ros_environment(base={'OMP_NUM_THREADS': '4'})['OMP_NUM_THREADS'] == '4'   # the user's choice wins
    with pytest.raises(ValueError, match='0..101'):
        ros_environment(150)
    user = ros_environment(1, base={'FASTRTPS_DEFAULT_PROFILES_FILE': '/etc/mine.xml', 'HOME': '/root'})
    assert user['FASTDDS_DEFAULT_PROFILES_FILE'] == '/etc/mine.xml'


def test_profile_has_large_shm_segment_and_udp():
    root = ET.parse(fastdds_profile_path()).getroot()
    ns = {'d': 'http://www.eprosima.com'}
    descs = root.findall('.//d:transport_descriptor', ns)
    kinds = {d.findtext('d:type', namespaces=ns): d for d in descs}
    assert set(kinds) == {'SHM', 'UDPv4'}
    assert int(kinds['SHM'].findtext('d:segment_size', namespaces=ns)) >= 32 * 2**20
    assert root.find('.//d:participant', ns).get('is_default_profile') == 'true'
    assert root.findtext('.//d:useBuiltinTransports', namespaces=ns) == 'false'


def test_qos_profiles():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy
    assert topics.sensor_qos().reliability == ReliabilityPolicy.BEST_EFFORT
    assert topics.bag_qos().history == HistoryPolicy.KEEP_ALL
    latched = topics.latched_qos()
    assert (latched.durability, latched.reliability, latched.depth) == (
        DurabilityPolicy.TRANSIENT_LOCAL, ReliabilityPolicy.RELIABLE, 1)
    with pytest.raises(ValueError, match='unknown QoS'):
        topics.qos_by_name('fast')
    assert topics.submap_frame(3) == 'submap_3'
