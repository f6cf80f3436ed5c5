"""Synchronised RGB-D input for a node: colour + depth matched by stamp, intrinsics from camera_info.

Bad input is logged and counted, never fatal: an image that does not decode, a wrong encoding, sizes that do
not match, a frame older than the last one delivered. A fault that repeats every frame (an unsupported
encoding, a size that differs from camera_info) is logged once per topic with what to change, then only
counted. Frames that arrive before any camera_info are held (up to ``hold``) and delivered once it comes, so
nothing is lost to a late camera_info. ``image_transport`` 'compressed' subscribes to image_transport's
``<color_topic>/compressed`` and ``<depth_topic>/compressedDepth`` instead of the raw topics. Frames are
delivered undistorted (``undistortion.py``) when camera_info carries distortion.
"""
from __future__ import annotations

from collections import deque
from typing import Callable

import numpy as np
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from . import topics
from .conversions import ConversionError
from .conversions.camera_info import camera_info_to_intrinsics
from .conversions.image import message_to_depth, message_to_rgb
from .node_runtime import declare
from .time_sync import ApproximateTimeSynchronizer, header_stamp_ns
from .undistortion import Undistortion

FrameCallback = Callable[[int, np.ndarray, np.ndarray, object], None]
TRANSPORTS = {'raw': (Image, '', ''), 'compressed': (CompressedImage, '/compressed', '/compressedDepth')}


class RGBDInput:
    def __init__(self, node, callback: FrameCallback, hold: int = 30):
        """Declares color_topic, depth_topic, camera_info_topic, image_transport, input_qos, sync_slop on
        ``node``."""
        transport = declare(node, 'image_transport', 'raw')
        if transport not in TRANSPORTS:
            raise ValueError(f"image_transport must be one of {sorted(TRANSPORTS)}, got {transport!r}")
        msg_type, color_suffix, depth_suffix = TRANSPORTS[transport]
        color = declare(node, 'color_topic', topics.relative(topics.COLOR_IMAGE)) + color_suffix
        depth = declare(node, 'depth_topic', topics.relative(topics.DEPTH_IMAGE)) + depth_suffix
        info = declare(node, 'camera_info_topic', topics.relative(topics.COLOR_INFO))
        qos = topics.qos_by_name(declare(node, 'input_qos', 'sensor'))
        slop = float(declare(node, 'sync_slop', 0.02))
        self.node, self.callback = node, callback
        self.log = node.get_logger()
        self.intrinsics = None
        self.held: deque = deque(maxlen=max(hold, 1))
        self.last_stamp = -1
        self.rejected = 0
        self.frame_id = ''               # the colour camera's header.frame_id, once a frame has arrived
        self.undistort = Undistortion()
        self._reported: set = set()      # (topic, fault) already logged once
        self.sync = ApproximateTimeSynchronizer(2, 10, slop, self._on_pair)
        node.create_subscription(msg_type, color, lambda m: self.sync.add(0, m), qos)
        node.create_subscription(msg_type, depth, lambda m: self.sync.add(1, m), qos)
        node.create_subscription(CameraInfo, info, self._on_info, qos)
        self.topics = (color, depth, info)

    def restart(self) -> None:
        """After a graph reset: frames may start over in time (a bag replayed again), held ones are dropped."""
        self.last_stamp = -1
        self.held.clear()

    def _reject(self, why: str, once: tuple | None = None) -> None:
        """Count a rejected frame and log why; a fault keyed by ``once`` (topic, kind) is logged only the
        first time, as it would otherwise repeat on every frame."""
        self.rejected += 1
        if once is not None:
            if once in self._reported:
                return
            self._reported.add(once)
            why += ' (logged once for this topic; later frames with it are rejected and counted silently)'
        self.log.error(f'input frame rejected ({self.rejected} so far): {why}')

    def _warn_once(self, key: tuple, text: str) -> None:
        if key not in self._reported:
            self._reported.add(key)
            self.log.warning(text)

    def _on_info(self, msg: CameraInfo) -> None:
        try:
            intr = camera_info_to_intrinsics(msg)
        except ConversionError as exc:
            self._reject(f'camera_info: {exc}')
            return
        first = self.intrinsics is None
        self.intrinsics = intr
        if first and self.held:
            self.log.info(f'camera_info arrived: delivering {len(self.held)} held frames')
            while self.held:
                self._deliver(*self.held.popleft())

    def _on_pair(self, color: Image, depth: Image) -> None:
        stamp = header_stamp_ns(depth)
        decoded = []
        for topic, msg, decode in ((self.topics[0], color, message_to_rgb), (self.topics[1], depth, message_to_depth)):
            try:
                decoded.append(decode(msg))
            except ConversionError as exc:
                encoding = getattr(msg, 'encoding', None) or getattr(msg, 'format', '')
                repeats = 'encoding' in str(exc)               # a stream's encoding does not change
                self._reject(f'{topic}: {exc}', (topic, 'decode', encoding) if repeats else None)
                return
        rgb, d = decoded
        if rgb.shape[:2] != d.shape:
            self._reject(f'colour {rgb.shape[:2]} and depth {d.shape} sizes differ (is depth registered to colour?)',
                         ('pair', 'size', rgb.shape[:2], d.shape))
            return
        if color.header.frame_id != depth.header.frame_id:
            self._warn_once(('pair', 'frame_id'), f"colour frame_id '{color.header.frame_id}' and depth frame_id "
                            f"'{depth.header.frame_id}' differ: Loopy assumes depth registered to the colour camera "
                            '(RealSense: aligned_depth_to_color); using it as if it were')
        self.frame_id = color.header.frame_id
        if self.intrinsics is None:
            if not self.held:
                self.log.warning(f'no camera_info on {self.topics[2]} yet: holding frames until it arrives')
            self.held.append((stamp, rgb, d))
            return
        self._deliver(stamp, rgb, d)

    def _deliver(self, stamp: int, rgb: np.ndarray, depth: np.ndarray) -> None:
        intr = self.intrinsics
        if (intr.width, intr.height) != (depth.shape[1], depth.shape[0]):
            self._reject(f'image {depth.shape[1]}x{depth.shape[0]} does not match camera_info '
                         f'{intr.width}x{intr.height} on {self.topics[2]}',
                         ('info', 'size', depth.shape, (intr.width, intr.height)))
            return
        if stamp <= self.last_stamp:
            self._reject(f'stamp {stamp} is not newer than the last frame ({self.last_stamp})')
            return
        if not np.any(depth > 0):
            self._reject('depth image has no valid pixel')
            return
        self.last_stamp = stamp
        self.callback(stamp, *self.undistort(rgb, depth, intr))
