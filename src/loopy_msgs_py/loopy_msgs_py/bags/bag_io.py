"""Write datasets to rosbag2 bags and read frames back.

Messages are built as rclpy types and serialized with rclpy's CDR, then stored through rosbags (no
rosbag2_py here). Bags in images may hold raw ``image_raw`` topics or their image_transport-style
compressed twins (``.../compressed`` jpeg/png colour, ``.../compressedDepth`` 16-bit png depth).
"""
from __future__ import annotations

import importlib
import struct
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import CameraInfo, CompressedImage

from .. import topics
from ..camera_model import Intrinsics
from ..conversions.camera_info import camera_info_to_intrinsics, intrinsics_to_camera_info
from ..conversions.image import (compressed_to_numpy, depth_to_image, message_to_depth, message_to_rgb,
                                 numpy_to_compressed, numpy_to_image)
from ..conversions.pose import matrix_to_pose_stamped, pose_stamped_to_matrix, sec_to_stamp, stamp_to_ns
from ..datasets.frame import Frame, RGBDDataset

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def get_message(msgtype: str) -> type:
    """The rclpy class of 'pkg/msg/Name' (rosidl_runtime_py is not installable here)."""
    pkg, kind, name = msgtype.split('/')
    if kind != 'msg':
        raise ValueError(f'not a message type: {msgtype}')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def msgtype_name(msg) -> str:
    """'sensor_msgs/msg/Image' for an rclpy message instance or class."""
    cls = msg if isinstance(msg, type) else type(msg)
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"

class BagWriter:
    """Thin rosbags Writer that takes rclpy messages (or pre-serialized CDR) and creates connections lazily."""

    def __init__(self, path: str | Path, storage: str = 'mcap', compress: bool = False):
        self.path = Path(path)
        self.single_file = self.path.suffix == '.mcap'
        if self.path.exists():
            raise FileExistsError(f'{self.path} exists already')
        if storage not in ('mcap', 'sqlite3'):
            raise ValueError(f"storage must be 'mcap' or 'sqlite3', got {storage!r}")
        if self.single_file and storage != 'mcap':
            raise ValueError('a .mcap output path needs mcap storage')
        self._dir = Path(tempfile.mkdtemp(prefix='.bag-', dir=self.path.parent)) / self.path.stem \
            if self.single_file else self.path
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        self._writer = Writer(self._dir, version=9, storage_plugin=plugin)
        if compress:
            mode = CompressionMode.STORAGE if storage == 'mcap' else CompressionMode.MESSAGE
            self._writer.set_compression(mode, CompressionFormat.ZSTD)
        self._writer.open()
        self._connections: dict[str, object] = {}
        self.count = 0

    def add_topic(self, topic: str, msgtype: str, offered_qos: tuple[Qos, ...] = ()) -> None:
        """``offered_qos``: the publishers' profiles, stored as rosbag2's offered_qos_profiles so that a
        player can offer them again (latched topics replay latched)."""
        if topic not in self._connections:
            self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=TYPESTORE,
                                                                   offered_qos_profiles=offered_qos)

    def write(self, topic: str, msg, stamp_ns: int) -> None:
        self.add_topic(topic, msgtype_name(msg))
        self._writer.write(self._connections[topic], int(stamp_ns), serialize_message(msg))
        self.count += 1

    def write_raw(self, topic: str, msgtype: str, data: bytes, stamp_ns: int) -> None:
        self.add_topic(topic, msgtype)
        self._writer.write(self._connections[topic], int(stamp_ns), data)
        self.count += 1

    def close(self) -> Path:
        self._writer.close()
        if self.single_file:
            (mcap,) = self._dir.glob('*.mcap')
            shutil.move(str(mcap), self.path)
            shutil.rmtree(self._dir.parent)
        return self.path

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def frame_messages(rgb: np.ndarray, depth_m: np.ndarray, intrinsics, stamp, frame_id: str = topics.CAMERA_OPTICAL_FRAME,
                   compressed: bool = False, color_format: str = 'jpeg', jpeg_quality: int = 90,
                   depth_encoding: str = '16UC1') -> tuple:
    """(colour, depth, camera_info) of one frame as a camera driver publishes them; ``compressed``: the
    image_transport compressed forms (jpeg or png colour, compressedDepth PNG in millimetres)."""
    if compressed:
        color = numpy_to_compressed(rgb, color_format, stamp, frame_id, jpeg_quality)
        depth = numpy_to_compressed(np.clip(np.rint(depth_m * 1000.0), 0, 65535).astype(np.uint16), stamp=stamp,
                                    frame_id=frame_id)
    else:
        color = numpy_to_image(rgb, 'rgb8', stamp, frame_id)
        depth = depth_to_image(depth_m, depth_encoding, stamp, frame_id)
    info = intrinsics_to_camera_info(intrinsics, frame_id=frame_id)
    info.header.stamp = stamp
    return color, depth, info


def write_dataset_bag(dataset: RGBDDataset, out: str | Path, storage: str = 'mcap',
                      depth_encoding: str = '16UC1', compressed_images: bool = False,
                      color_format: str = 'jpeg', jpeg_quality: int = 90, progress=None,
                      frame_id: str = topics.CAMERA_OPTICAL_FRAME) -> Path:
    """One bag with colour, depth, camera_info and ground-truth pose per frame, stamped with dataset time."""
    with BagWriter(out, storage, compress=True) as bag:
        for i in range(len(dataset)):
            f = dataset[i]
            stamp = sec_to_stamp(f.stamp)
            ns = stamp_to_ns(stamp)
            color, depth, info = frame_messages(f.rgb, f.depth, dataset.intrinsics, stamp, frame_id, compressed_images,
                                                color_format, jpeg_quality, depth_encoding)
            color_topic, depth_topic, info_topic = topics.camera_topics('compressed' if compressed_images else 'raw')
            bag.write(color_topic, color, ns)
            bag.write(depth_topic, depth, ns)
            bag.write(info_topic, info, ns)
            if f.gt_pose is not None:
                bag.write(topics.GROUND_TRUTH_POSE, matrix_to_pose_stamped(f.gt_pose, stamp, topics.MAP_FRAME), ns)
            if progress:
                progress(i + 1, len(dataset))
    return Path(out)

@dataclass
class BagMessage:
    topic: str
    msgtype: str
    stamp_ns: int      # bag (log) time
    data: bytes        # CDR

    def decode(self):
        return deserialize_message(self.data, get_message(self.msgtype))

def iter_bag(path: str | Path, topics_filter: set[str] | None = None) -> Iterator[BagMessage]:
    with Reader(path) as reader:
        conns = [c for c in reader.connections if topics_filter is None or c.topic in topics_filter]
        if not conns:  # rosbags reads every connection when given none
            return
        for conn, ts, data in reader.messages(connections=conns):
            yield BagMessage(conn.topic, conn.msgtype, ts, bytes(data))

def offered_qos(profile: QoSProfile) -> Qos:
    """An rclpy QoS profile as rosbag2 records it."""
    zero = QosTime(0, 0)
    return Qos(QosHistory(int(profile.history)), int(profile.depth), QosReliability(int(profile.reliability)),
               QosDurability(int(profile.durability)), zero, zero, QosLiveliness.SYSTEM_DEFAULT, zero, False)


def latched_topics(path: str | Path) -> dict[str, QoSProfile]:
    """Topics every recorded publisher of which offered transient local, and the profile to replay them
    with (reliable, keep last, the largest recorded depth)."""
    out: dict[str, list] = {}
    with Reader(path) as reader:
        for c in reader.connections:
            out.setdefault(c.topic, []).extend(getattr(c.ext, 'offered_qos_profiles', ()) or [None])
    latched = QosDurability.TRANSIENT_LOCAL
    return {t: QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(max(q.depth for q in qs), 1),
                          reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
            for t, qs in out.items() if all(q is not None and q.durability == latched for q in qs)}


def bag_topics(path: str | Path) -> dict[str, tuple[str, int]]:
    """topic -> (msgtype, message count)."""
    with Reader(path) as reader:
        out: dict[str, tuple[str, int]] = {}
        for c in reader.connections:
            t, n = out.get(c.topic, (c.msgtype, 0))
            out[c.topic] = (t, n + c.msgcount)
        return out

def decompressed(msg):
    """A CompressedImage turned into the raw Image a camera driver would have published."""
    if not isinstance(msg, CompressedImage):
        return msg
    arr, enc = compressed_to_numpy(msg)
    return numpy_to_image(arr, enc, msg.header.stamp, msg.header.frame_id)

IMAGE_TYPES = ('sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage')


def header_stamp_ns(cdr: bytes) -> int | None:
    """The header stamp of a serialized image (what the tracker acknowledges; it differs from the bag time in
    a bag whose stamps repeat or run backwards): an image starts with a std_msgs/Header, int32 sec and
    uint32 nanosec after the 4-byte CDR encapsulation."""
    if len(cdr) < 12 or cdr[:2] not in (b'\x00\x00', b'\x00\x01'):
        return None
    sec, nsec = struct.unpack(('<' if cdr[1] == 1 else '>') + 'iI', cdr[4:12])
    return sec * 1_000_000_000 + nsec


def image_stamps(path: str | Path) -> list[int]:
    """Sorted header stamps (ns, exact) of the colour images: what read_bag_frames' float seconds round."""
    color_topics = {topics.COLOR_IMAGE, topics.COLOR_IMAGE + topics.COMPRESSED_SUFFIX['color']}
    return sorted({header_stamp_ns(m.data) for m in iter_bag(path, color_topics)})


def read_bag_frames(path: str | Path) -> tuple[list[Frame], Intrinsics | None]:
    """All frames of a camera bag, joined by exact header stamp (raw or compressed image topics)."""
    color_topics = {topics.COLOR_IMAGE, topics.COLOR_IMAGE + topics.COMPRESSED_SUFFIX['color']}
    depth_topics = {topics.DEPTH_IMAGE, topics.DEPTH_IMAGE + topics.COMPRESSED_SUFFIX['depth']}
    colors, depths, poses = {}, {}, {}
    intr = None
    for m in iter_bag(path, color_topics | depth_topics | {topics.COLOR_INFO, topics.GROUND_TRUTH_POSE}):
        msg = m.decode()
        key = stamp_to_ns(msg.header.stamp)
        if m.topic in color_topics:
            colors[key] = msg
        elif m.topic in depth_topics:
            depths[key] = msg
        elif m.topic == topics.GROUND_TRUTH_POSE:
            poses[key] = pose_stamped_to_matrix(msg)
        elif intr is None and isinstance(msg, CameraInfo):
            intr = camera_info_to_intrinsics(msg)
    frames = []
    for i, key in enumerate(sorted(set(colors) & set(depths))):
        frames.append(Frame(i, key * 1e-9, message_to_rgb(colors[key]), message_to_depth(depths[key]), intr,
                            poses.get(key)))
    return frames, intr


def read_intrinsics(path: str | Path) -> Intrinsics | None:
    """The colour camera's intrinsics from the bag's first camera_info (None when it has none)."""
    for m in iter_bag(path, {topics.COLOR_INFO}):
        return camera_info_to_intrinsics(m.decode())
    return None


def read_ground_truth(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(stamps in s, poses (N, 4, 4)) from a bag's /ground_truth/pose topic."""
    stamps, poses = [], []
    for m in iter_bag(path, {topics.GROUND_TRUTH_POSE}):
        msg = m.decode()
        stamps.append(stamp_to_ns(msg.header.stamp) * 1e-9)
        poses.append(pose_stamped_to_matrix(msg))
    return np.array(stamps), np.array(poses).reshape(-1, 4, 4)

