"""The one place that sets a Loopy process's DDS environment.

Every node, the launcher and every test derive their environment from here so that the Fast DDS
profile (large shared-memory segment), the domain id and the log folder are never forgotten. The domain and
the discovery range are the user's (ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE), so RViz or another host
on the same domain sees the graph; isolating runs from each other is the tests' business (conftest).
The profile only reaches Loopy's own processes, through their environment.
"""
from __future__ import annotations

import os
import tempfile
from importlib import resources
from pathlib import Path

RMW_IMPLEMENTATION = 'rmw_fastrtps_cpp'


def fastdds_profile_path() -> Path:
    return Path(str(resources.files('loopy_msgs_py') / 'config' / 'fastdds_profile.xml'))


def ros_environment(domain_id: int | None = None, log_dir: str | os.PathLike | None = None,
                    base: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a (child) process: base env plus Loopy's DDS settings and one OpenMP thread.

    ``domain_id`` must be 0..101 (higher ids fail with Fast DDS on loopback). ``LD_LIBRARY_PATH`` and the
    ROS wheels' bootstrap guard travel together because they are inherited from ``base`` untouched.
    """
    env = dict(os.environ if base is None else base)
    profile = str(fastdds_profile_path())
    # A profile the user chose is respected (it must then provide a large enough SHM segment itself).
    profile = env.get('FASTRTPS_DEFAULT_PROFILES_FILE') or env.get('FASTDDS_DEFAULT_PROFILES_FILE') or profile
    env['FASTRTPS_DEFAULT_PROFILES_FILE'] = profile
    env['FASTDDS_DEFAULT_PROFILES_FILE'] = profile
    env.setdefault('RMW_IMPLEMENTATION', RMW_IMPLEMENTATION)
    if domain_id is not None:
        if not 0 <= int(domain_id) <= 101:
            raise ValueError(f'ROS_DOMAIN_ID must be in 0..101, got {domain_id}')
        env['ROS_DOMAIN_ID'] = str(int(domain_id))
    if log_dir is not None:
        env['ROS_LOG_DIR'] = str(log_dir)
    elif 'ROS_LOG_DIR' not in env and 'HOME' not in env:
        env['ROS_LOG_DIR'] = tempfile.mkdtemp(prefix='loopy-roslog-')
    env.setdefault('PYTHONUNBUFFERED', '1')
    # Open3D's OpenMP regions on one thread each (torch's pools are sized by the nodes): three busy nodes on
    # two cores with two OpenMP threads each spent about 10 % more CPU for the same capture (docs/deviations.md 44)
    env.setdefault('OMP_NUM_THREADS', '1')
    return env


def apply_ros_environment(domain_id: int | None = None, log_dir: str | os.PathLike | None = None) -> None:
    """Set Loopy's DDS settings in this process; call before ``rclpy.init``."""
    os.environ.update(ros_environment(domain_id, log_dir))
