"""Synchronised RGB-D input for a node: colour + depth matched by stamp, intrinsics from camera_info.

Bad input is logged and counted, never fatal: an image that does not decode, a wrong encoding, sizes that do
not match, a frame older than the last one delivered. Frames that arrive before any camera_info are held
(up to ``hold``) and delivered once it comes, so nothing is lost to a late camera_info.
"""
from __future__ import annotations

from collections import deque
from typing import Callable

import numpy as np
from sensor_msgs.msg import CameraInfo, Image

from . import topics
from .conversions import ConversionError
from .conversions.camera_info import camera_info_to_intrinsics
from .conversions.image import image_to_depth, image_to_rgb
from .node_runtime import declare
from .time_sync import ApproximateTimeSynchronizer, header_stamp_ns

FrameCallback = Callable[[int, np.ndarray, np.ndarray, object], None]


class RGBDInput:
    def __init__(self, node, callback: FrameCallback, hold: int = 30):
        """Declares color_topic, depth_topic, camera_info_topic, input_qos, sync_slop on ``node``."""
        color = declare(node, 'color_topic', topics.COLOR_IMAGE)
        depth = declare(node, 'depth_topic', topics.DEPTH_IMAGE)
        info = declare(node, 'camera_info_topic', topics.COLOR_INFO)
        qos = topics.qos_by_name(declare(node, 'input_qos', 'sensor'))
        slop = float(declare(node, 'sync_slop', 0.02))
        self.node, self.callback = node, callback
        self.log = node.get_logger()
        self.intrinsics = None
        self.held: deque = deque(maxlen=max(hold, 1))
        self.last_stamp = -1
        self.rejected = 0
        self.sync = ApproximateTimeSynchronizer(2, 10, slop, self._on_pair)
        node.create_subscription(Image, color, lambda m: self.sync.add(0, m), qos)
        node.create_subscription(Image, depth, lambda m: self.sync.add(1, m), qos)
        node.create_subscription(CameraInfo, info, self._on_info, qos)
        self.topics = (color, depth, info)

    def _reject(self, why: str) -> None:
        self.rejected += 1
        self.log.error(f'input frame rejected ({self.rejected} so far): {why}')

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
        try:
            rgb, d = image_to_rgb(color), image_to_depth(depth)
        except ConversionError as exc:
            self._reject(str(exc))
            return
        if rgb.shape[:2] != d.shape:
            self._reject(f'colour {rgb.shape[:2]} and depth {d.shape} sizes differ')
            return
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
                         f'{intr.width}x{intr.height}')
            return
        if stamp <= self.last_stamp:
            self._reject(f'stamp {stamp} is not newer than the last frame ({self.last_stamp})')
            return
        if not np.any(depth > 0):
            self._reject('depth image has no valid pixel')
            return
        self.last_stamp = stamp
        self.callback(stamp, rgb, depth, intr)
