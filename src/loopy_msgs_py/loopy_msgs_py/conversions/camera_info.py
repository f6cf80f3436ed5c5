"""sensor_msgs/CameraInfo <-> Intrinsics."""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import CameraInfo

from ..camera_model import Intrinsics
from . import ConversionError


def camera_info_to_intrinsics(msg: CameraInfo) -> Intrinsics:
    k = np.asarray(msg.k, dtype=np.float64)
    if k.shape != (9,):
        raise ConversionError(f'CameraInfo.k has {k.size} values, expected 9')
    if msg.width <= 0 or msg.height <= 0:
        raise ConversionError(f'CameraInfo has empty size {msg.width}x{msg.height}')
    fx, fy, cx, cy = k[0], k[4], k[2], k[5]
    if not (np.isfinite(k).all() and fx > 0 and fy > 0):
        raise ConversionError(f'CameraInfo.k is not a valid pinhole matrix: {k.tolist()}')
    return Intrinsics(int(msg.width), int(msg.height), float(fx), float(fy), float(cx), float(cy),
                      tuple(float(x) for x in msg.d), msg.distortion_model or 'plumb_bob')


def intrinsics_to_camera_info(intr: Intrinsics, stamp=None, frame_id: str = '') -> CameraInfo:
    msg = CameraInfo()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.width, msg.height = int(intr.width), int(intr.height)
    msg.distortion_model = intr.distortion_model
    msg.d = [float(x) for x in intr.distortion]
    msg.k = intr.K.reshape(-1).tolist()
    msg.r = np.eye(3).reshape(-1).tolist()
    p = np.zeros((3, 4))
    p[:3, :3] = intr.K
    msg.p = p.reshape(-1).tolist()
    return msg
