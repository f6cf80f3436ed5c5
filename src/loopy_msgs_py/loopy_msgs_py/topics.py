"""Topic names, frame ids and QoS profiles of the Loopy graph (see docs/interfaces.md)."""
from __future__ import annotations

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

# Sensor input (a camera driver's or the bag player's defaults).
COLOR_IMAGE = '/camera/color/image_raw'
DEPTH_IMAGE = '/camera/depth/image_raw'
COLOR_INFO = '/camera/color/camera_info'
GROUND_TRUTH_POSE = '/ground_truth/pose'
CLOCK = '/clock'
# image_transport's compressed twins of the colour and depth topics
COMPRESSED_SUFFIX = {'color': '/compressed', 'depth': '/compressedDepth'}


def camera_topics(transport: str = 'raw') -> tuple[str, str, str]:
    """The colour, depth and camera_info topics a node reads under ``transport`` (raw or compressed)."""
    suffix = COMPRESSED_SUFFIX if transport == 'compressed' else {'color': '', 'depth': ''}
    return COLOR_IMAGE + suffix['color'], DEPTH_IMAGE + suffix['depth'], COLOR_INFO

# Graph outputs and internal traffic.
POSE = '/loopy/pose'
ODOMETRY = '/loopy/odometry'
PATH = '/loopy/path'
KEYFRAMES = '/loopy/keyframes'
TRACKING_STATUS = '/loopy/tracking_status'   # per frame, the image stamp: tracking, relocalized, new_chain or lost
TRACKED_FRAMES = '/loopy/tracked_frames'     # graph-internal: each frame's pose in its submap's frame
ACTIVE_SUBMAP_MODEL = '/loopy/active_submap/model'
ACTIVE_SUBMAP_DECODERS = '/loopy/active_submap/decoders'
SUBMAP_CLOUDS = '/loopy/submaps/cloud'
MAP_CLOUD = '/loopy/map'
CORRECTIONS = '/loopy/corrections'
LOOP_MARKERS = '/loopy/loop_closures/markers'
MESH = '/loopy/mesh'                         # the end-of-capture mesh (Marker TRIANGLE_LIST, latched)
LOOP_STATUS = '/loopy/loop_closer/status'
RESET = '/loopy/reset'                       # std_msgs/Header: every node drops its state (graph_reset)
PLAYER_ACK = '/loopy/ack'
DIAGNOSTICS = '/diagnostics'                # each node's health, 1 Hz (diagnostic_msgs, as rqt_robot_monitor reads)

# Frames (REP-105 / REP-103).
MAP_FRAME = 'map'
ODOM_FRAME = 'odom'
BASE_FRAME = 'base_link'
CAMERA_OPTICAL_FRAME = 'camera_color_optical_frame'


def relative(name: str) -> str:
    """A default topic name as nodes open it: relative, so that ``-r __ns:=/robot1`` moves it to
    /robot1/...; the constants above are the names it resolves to in the root namespace (as bags hold
    them). /clock, /diagnostics and /tf stay absolute, as ROS tools expect them."""
    return name.lstrip('/')


def submap_frame(submap_id: int) -> str:
    return f'submap_{int(submap_id)}'


def submap_id(frame_id: str) -> int:
    """The id in a ``submap_<id>`` frame; ValueError for any other frame."""
    prefix, _, number = frame_id.rpartition('_')
    if prefix != 'submap' or not number.isdigit():
        raise ValueError(f'{frame_id!r} is not a submap_<id> frame')
    return int(number)


def sensor_qos(depth: int = 5) -> QoSProfile:
    """Live camera input: best effort, keep last; a late frame is worth less than a fresh one."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)


def bag_qos() -> QoSProfile:
    """Bag replay and graph-internal streams: reliable keep-all, so a slow reader loses nothing
    (a fast writer is held back instead)."""
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def stream_qos() -> QoSProfile:
    """Graph-internal streams that must not lose their first samples (tracked frames, keyframes, acks):
    reliable, keep all, transient local, so a reader matched late (slow discovery on a loaded machine)
    still receives everything written before the match."""
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def latched_qos() -> QoSProfile:
    """Models, maps and corrections: the newest value reaches late joiners (reliable + transient local)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def qos_by_name(name: str) -> QoSProfile:
    """QoS from a parameter value: 'sensor', 'reliable' or 'latched'."""
    table = {'sensor': sensor_qos, 'reliable': bag_qos, 'latched': latched_qos}
    if name not in table:
        raise ValueError(f"unknown QoS '{name}', expected one of {sorted(table)}")
    return table[name]()


def matching_qos(publisher_infos) -> QoSProfile:
    """A subscription that matches every publisher of a topic (rclpy TopicEndpointInfo list): best effort if
    any publisher is, transient local if all are, so latched topics are caught and best-effort streams match."""
    best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in publisher_infos)
    latched = all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in publisher_infos)
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
