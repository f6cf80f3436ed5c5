"""Shared fixtures: a unique ROS_DOMAIN_ID per test process, small generated sequences."""
from __future__ import annotations

import itertools
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
BUNDLED_BAG = REPO / 'bags' / 'synthetic_room_loop'
REAL_BAG = REPO / 'bags' / 'tum_fr1_rpy_300'      # 300 real Kinect frames (bags/README.md)
VENV_BIN = Path(sys.executable).parent
_domains = itertools.count()
# the product uses the user's discovery range; tests keep their graphs on this host
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
LIVE_PROCESSES: list = []        # node processes tests started (test_dds_processes.start)


def next_domain_id() -> int:
    """Distinct per test (counter) and per pytest process (pid), inside Fast DDS's usable 1..101."""
    return 1 + (os.getpid() * 13 + next(_domains) * 7) % 100


@pytest.fixture(autouse=True)
def reap_node_processes():
    """A node that a failed test left running would load the 2 cores under every later test: kill it."""
    yield
    while LIVE_PROCESSES:
        proc = LIVE_PROCESSES.pop()
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)


@pytest.fixture
def ros_env(tmp_path):
    from loopy_msgs_py.process_env import ros_environment
    return ros_environment(next_domain_id(), tmp_path / 'roslog')


@pytest.fixture(scope='session')
def bag_frames():
    """The bundled bag's first 6 frames and their true poses."""
    from loopy_msgs_py.bags.bag_io import read_bag_frames, read_ground_truth
    frames, _ = read_bag_frames(BUNDLED_BAG)
    _, gt = read_ground_truth(BUNDLED_BAG)
    return list(frames)[:6], gt[:6]


@pytest.fixture(scope='session')
def small_sequence(tmp_path_factory):
    """The first 24 frames (0.8 s) of a 300-frame loop, 160x120, noisy depth, shared by the session: the bundled
    bag's camera speed. (24 frames of a whole loop moved 30 cm and 15 deg a frame: odometry failed on most,
    every frame started a submap, and one run of the graph took five minutes.)"""
    from loopy_msgs_py.synthetic.generate import SequenceSpec, generate_sequence
    out = tmp_path_factory.mktemp('seq') / 'room'
    return generate_sequence(out, SequenceSpec(frames=24, width=160, height=120, seed=3, loop_frames=300))


@pytest.fixture(scope='session')
def small_bag(small_sequence, tmp_path_factory):
    from loopy_msgs_py.bags.bag_io import write_dataset_bag
    from loopy_msgs_py.datasets import open_dataset
    out = tmp_path_factory.mktemp('bag') / 'small_bag'
    write_dataset_bag(open_dataset(small_sequence), out)
    return out


def run_exe(name: str, *args, env=None, timeout=120, check=True) -> subprocess.CompletedProcess:
    r = subprocess.run([str(VENV_BIN / name), *args], env=env, capture_output=True, text=True, timeout=timeout)
    if check and r.returncode != 0:
        raise AssertionError(f'{name} failed ({r.returncode}):\n{r.stdout}\n{r.stderr}')
    return r


def recorded_submap_ids(mcap: Path) -> set[str]:
    """The submaps whose cloud a graph run's output bag holds (one frame_id per submap)."""
    from loopy_msgs_py import topics
    from loopy_msgs_py.bags.bag_io import iter_bag
    return {msg.decode().header.frame_id for msg in iter_bag(mcap, {topics.SUBMAP_CLOUDS})}
