"""Synchronised RGB-D input for a node: colour + depth matched by stamp, intrinsics from camera_info.

Bad input is logged and counted by reason (``REJECT_REASONS``), never fatal: an image that does not decode, a
wrong encoding, sizes that do not match, a frame not newer than the last one delivered, a depth image without
one valid pixel. Each reason is logged in full the first time, then summarised at most every ``LOG_EVERY_S``
(a fault often repeats on every frame). Frames that arrive before any camera_info are held (up to ``hold``)
and delivered once it comes, so nothing is lost to a late camera_info. The first camera_info is kept: a later
one that differs is logged once and ignored (a calibration does not change mid-stream; restart the node for a
new one). Colour frames that never reach the node (a best-effort queue overwritten while the node was busy,
or lost on the network) are counted from the gaps in their writer's publication sequence numbers
(``not_received``), and colour frames that arrive but never pair with a depth image are counted too
(``unpaired``), so that every frame the camera sent is accounted for. ``image_transport`` 'compressed'
subscribes to image_transport's
``<color_topic>/compressed`` and ``<depth_topic>/compressedDepth`` instead of the raw topics. Frames are
delivered undistorted (``undistortion.py``) when camera_info carries distortion.
"""
from __future__ import annotations

import time
from collections import Counter, deque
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
TRANSPORTS = {'raw': (Image, '', ''),
              'compressed': (CompressedImage, topics.COMPRESSED_SUFFIX['color'], topics.COMPRESSED_SUFFIX['depth'])}
REJECT_REASONS = ('decode', 'encoding', 'size_mismatch', 'camera_info_size', 'stamp_not_newer', 'no_valid_depth',
                  'camera_info_invalid', 'held_too_long')
# a frame rejected for one of these was a camera frame lost (the camera moved on meanwhile); a stamp that is not
# newer is a repeat or a late frame, and a camera_info is no frame
FRAME_LOSS_REASONS = frozenset(REJECT_REASONS) - {'stamp_not_newer', 'camera_info_invalid'}
LOG_EVERY_S = 10.0


class RGBDInput:
    def __init__(self, node, callback: FrameCallback, hold: int = 150,
                 on_skip: Callable[[int, bool], None] | None = None):
        """Declares color_topic, depth_topic, camera_info_topic, image_transport, input_qos, sync_slop on
        ``node``. ``on_skip(stamp_ns, held)``: a frame was rejected, or held until camera_info comes (a
        lockstep tracker acknowledges it so that the player goes on). ``hold``: 5 s at 30 Hz."""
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
        self.rejected_by: Counter = Counter()
        self.on_skip = on_skip
        self._last_log: dict[str, float] = {}
        self.frame_id = ''               # the colour camera's header.frame_id, once a frame has arrived
        self.undistort = Undistortion()
        self._reported: set = set()      # (topic, fault) already logged once
        self.sync = ApproximateTimeSynchronizer(2, 10, slop, self._on_pair)
        self.not_received = 0
        self._color_sequence: int | None = None
        node.create_subscription(msg_type, color, self._on_color, qos)
        node.create_subscription(msg_type, depth, lambda m: self.sync.add(1, m), qos)
        node.create_subscription(CameraInfo, info, self._on_info, qos)
        self.topics = (color, depth, info)

    def restart(self) -> None:
        """After a graph reset: frames may start over in time (a bag replayed again), held ones are dropped."""
        self.last_stamp = -1
        self.held.clear()

    @property
    def unpaired(self) -> int:
        return self.sync.unmatched[0]

    def _on_color(self, msg, info: dict) -> None:
        """A gap in the writer's sequence numbers is frames this node never took. Counting starts at the first
        frame taken (frames sent before the node was there are not its loss); a number that goes back is a new
        writer (a restarted driver or player), so counting starts over."""
        seq = info.get('publication_sequence_number')
        if seq is not None:
            if self._color_sequence is not None and seq > self._color_sequence:
                self.not_received += seq - self._color_sequence - 1
            self._color_sequence = seq
        self.sync.add(0, msg)

    @property
    def rejected(self) -> int:
        return sum(self.rejected_by.values())

    @property
    def missed(self) -> int:
        """Camera frames never delivered: not received, unpaired, or rejected for what they held."""
        lost = sum(n for reason, n in self.rejected_by.items() if reason in FRAME_LOSS_REASONS)
        return self.not_received + self.unpaired + lost

    def _reject(self, reason: str, why: str, stamp: int | None = None) -> None:
        """Count a rejected frame under ``reason`` and log why: in full the first time, then at most every
        LOG_EVERY_S with the count."""
        self.rejected_by[reason] += 1
        now = time.monotonic()
        last = self._last_log.get(reason)
        if last is None or now - last >= LOG_EVERY_S:
            n = self.rejected_by[reason]
            note = f' (logged once for this topic; later frames with it are counted, summarised at most every ' \
                   f'{LOG_EVERY_S:g} s)' if last is None else f' ({n} rejected for {reason} so far)'
            self.log.error(f'input frame rejected ({reason}; {self.rejected} so far): {why}; the frame is dropped'
                           + note)
            self._last_log[reason] = now
        if stamp is not None and self.on_skip is not None:
            self.on_skip(stamp, False)

    def _warn_once(self, key: tuple, text: str) -> None:
        if key not in self._reported:
            self._reported.add(key)
            self.log.warning(text)

    def _on_info(self, msg: CameraInfo) -> None:
        try:
            intr = camera_info_to_intrinsics(msg)
        except ConversionError as exc:
            self._reject('camera_info_invalid', f'camera_info: {exc}')
            return
        first = self.intrinsics is None
        if not first:
            if intr != self.intrinsics:
                self._warn_once(('info', 'changed'), f'camera_info on {self.topics[2]} changed mid-stream '
                                f'({self.intrinsics} -> {intr}): keeping the first; restart the node for a new '
                                'calibration')
            return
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
                self._reject('encoding' if 'encoding' in str(exc) else 'decode', f'{topic}: {exc}', stamp)
                return
        rgb, d = decoded
        if rgb.shape[:2] != d.shape:
            self._reject('size_mismatch', f'colour {rgb.shape[:2]} and depth {d.shape} sizes differ (is depth '
                         'registered to colour?)', stamp)
            return
        if color.header.frame_id != depth.header.frame_id:
            self._warn_once(('pair', 'frame_id'), f"colour frame_id '{color.header.frame_id}' and depth frame_id "
                            f"'{depth.header.frame_id}' differ: Loopy assumes depth registered to the colour camera "
                            '(RealSense: aligned_depth_to_color); using it as if it were')
        self.frame_id = color.header.frame_id
        if self.intrinsics is None:
            if not self.held:
                self.log.warning(f'no camera_info on {self.topics[2]} yet: holding frames until it arrives')
            if len(self.held) == self.held.maxlen:
                self._reject('held_too_long', f'no camera_info after {self.held.maxlen} frames: the oldest held '
                             'frame')
            self.held.append((stamp, rgb, d))
            if self.on_skip is not None:
                self.on_skip(stamp, True)
            return
        self._deliver(stamp, rgb, d)

    def _deliver(self, stamp: int, rgb: np.ndarray, depth: np.ndarray) -> None:
        intr = self.intrinsics
        if (intr.width, intr.height) != (depth.shape[1], depth.shape[0]):
            self._reject('camera_info_size', f'image {depth.shape[1]}x{depth.shape[0]} does not match camera_info '
                         f'{intr.width}x{intr.height} on {self.topics[2]}', stamp)
            return
        if stamp <= self.last_stamp:
            self._reject('stamp_not_newer', f'stamp {stamp} is not newer than the last frame ({self.last_stamp})',
                         stamp)
            return
        if not np.any(depth > 0):
            self._reject('no_valid_depth', 'depth image has no valid pixel (all zero, NaN, inf or negative)', stamp)
            return
        self.last_stamp = stamp
        self.callback(stamp, *self.undistort(rgb, depth, intr))
