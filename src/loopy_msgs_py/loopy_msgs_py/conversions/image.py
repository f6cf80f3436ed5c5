"""sensor_msgs/Image and CompressedImage <-> numpy (the cv_bridge subset Loopy needs).

Depth convention inside Loopy: float32 metres, 0 where invalid. On the wire (REP-118) 16UC1 is millimetres
with 0 invalid and 32FC1 is metres with NaN (or 0, or +-Inf) invalid.
"""
from __future__ import annotations

import struct

import cv2
import numpy as np
from sensor_msgs.msg import CompressedImage, Image

from . import ConversionError

# encoding -> (numpy dtype, channels); yuv422 / uyvy and yuv422_yuy2 / yuyv hold 2 bytes per pixel
ENCODINGS = {
    'rgb8': (np.uint8, 3), 'bgr8': (np.uint8, 3), 'rgba8': (np.uint8, 4), 'bgra8': (np.uint8, 4),
    'mono8': (np.uint8, 1), 'yuv422': (np.uint8, 2), 'uyvy': (np.uint8, 2), 'yuv422_yuy2': (np.uint8, 2),
    'yuyv': (np.uint8, 2), '16UC1': (np.uint16, 1), 'mono16': (np.uint16, 1), '32FC1': (np.float32, 1),
}
COLOR_ENCODINGS = ('rgb8', 'bgr8', 'rgba8', 'bgra8', 'mono8', 'yuv422', 'uyvy', 'yuv422_yuy2', 'yuyv')
_YUV422 = {'yuv422': cv2.COLOR_YUV2RGB_UYVY, 'uyvy': cv2.COLOR_YUV2RGB_UYVY,
           'yuv422_yuy2': cv2.COLOR_YUV2RGB_YUYV, 'yuyv': cv2.COLOR_YUV2RGB_YUYV}
PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
# compressed_depth_image_transport prepends a ConfigHeader {int32 format; float32 depthParam[2]}; 32FC1
# depth travels as quantised inverse depth v = A / d + B (0 = invalid), A and B in depthParam.
_DEPTH_HEADER = struct.Struct('<iff')
_INVERSE_DEPTH_A, _INVERSE_DEPTH_MAX_M = 10000.0, 10.0   # what numpy_to_compressed writes (0.6 mm at 2.5 m)


def image_to_numpy(msg: Image) -> np.ndarray:
    """The image's pixels in its own encoding: HxW or HxWx3, a fresh array (no view of the message)."""
    if msg.encoding not in ENCODINGS:
        raise ConversionError(f"unsupported image encoding '{msg.encoding}' (supported: {sorted(ENCODINGS)})")
    dtype, channels = ENCODINGS[msg.encoding]
    dtype = np.dtype(dtype).newbyteorder('>' if msg.is_bigendian else '<')
    h, w = int(msg.height), int(msg.width)
    if h <= 0 or w <= 0:
        raise ConversionError(f'image has empty size {w}x{h}')
    row_bytes = w * channels * dtype.itemsize
    if msg.step < row_bytes:
        raise ConversionError(f'image step {msg.step} < width*channels*bytes = {row_bytes} ({msg.encoding})')
    if msg.step % dtype.itemsize:
        raise ConversionError(f'image step {msg.step} is not a multiple of the pixel size {dtype.itemsize}')
    data = msg.data
    if len(data) != msg.step * h:
        raise ConversionError(f'image data has {len(data)} bytes, expected step*height = {msg.step * h}')
    buf = np.frombuffer(bytes(data) if not isinstance(data, (bytes, bytearray, memoryview, np.ndarray)) else data,
                        dtype=np.uint8)
    rows = buf.reshape(h, msg.step)[:, :row_bytes]
    arr = np.ascontiguousarray(rows).view(dtype).astype(dtype.newbyteorder('='), copy=True)
    return arr.reshape(h, w, channels) if channels > 1 else arr.reshape(h, w)


def numpy_to_image(arr: np.ndarray, encoding: str, stamp=None, frame_id: str = '') -> Image:
    if encoding not in ENCODINGS:
        raise ConversionError(f"unsupported image encoding '{encoding}'")
    dtype, channels = ENCODINGS[encoding]
    arr = np.asarray(arr)
    shape_ok = arr.ndim == 3 and arr.shape[2] == channels if channels > 1 else arr.ndim == 2
    if not shape_ok:
        raise ConversionError(f'array of shape {arr.shape} cannot be encoded as {encoding}')
    if arr.dtype != dtype:
        raise ConversionError(f'array of dtype {arr.dtype} cannot be encoded as {encoding} ({np.dtype(dtype)})')
    msg = Image()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(arr.shape[0]), int(arr.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(arr.shape[1] * channels * np.dtype(dtype).itemsize)
    msg.data = np.ascontiguousarray(arr, dtype=np.dtype(dtype).newbyteorder('<')).tobytes()
    return msg


def image_to_rgb(msg: Image) -> np.ndarray:
    """Colour image as HxWx3 uint8 RGB, from any of COLOR_ENCODINGS."""
    if msg.encoding not in COLOR_ENCODINGS:
        raise ConversionError(f"'{msg.encoding}' is not a colour encoding ({', '.join(COLOR_ENCODINGS)})")
    if msg.encoding in _YUV422 and msg.width % 2:
        raise ConversionError(f'{msg.encoding} image has odd width {msg.width}')
    arr = image_to_numpy(msg)
    if msg.encoding in ('rgb8', 'rgba8'):
        return np.ascontiguousarray(arr[..., :3])
    if msg.encoding in ('bgr8', 'bgra8'):
        return np.ascontiguousarray(arr[..., 2::-1])
    if msg.encoding == 'mono8':
        return np.repeat(arr[..., None], 3, axis=2)
    return cv2.cvtColor(arr, _YUV422[msg.encoding])


def depth_to_metres(raw: np.ndarray, encoding: str) -> np.ndarray:
    """16UC1 millimetres or 32FC1 metres -> float32 metres with 0 where invalid (REP-118)."""
    if encoding in ('16UC1', 'mono16'):
        return raw.astype(np.float32) * np.float32(1e-3)
    if encoding == '32FC1':
        d = raw.astype(np.float32, copy=True)
        d[~np.isfinite(d) | (d < 0)] = 0.0
        return d
    raise ConversionError(f"'{encoding}' is not a depth encoding (16UC1, 32FC1)")


def image_to_depth(msg: Image) -> np.ndarray:
    return depth_to_metres(image_to_numpy(msg), msg.encoding)


def depth_to_image(depth_m: np.ndarray, encoding: str = '16UC1', stamp=None, frame_id: str = '') -> Image:
    """Metres (0 or non-finite = invalid) -> 16UC1 millimetres (0 invalid) or 32FC1 metres (NaN invalid)."""
    d = np.asarray(depth_m, dtype=np.float32)
    invalid = ~np.isfinite(d) | (d <= 0)
    if encoding == '16UC1':
        mm = np.rint(np.where(invalid, 0.0, d) * 1000.0)
        if mm.max(initial=0) > 65535:
            raise ConversionError('depth beyond 65.535 m cannot be stored as 16UC1 millimetres')
        return numpy_to_image(mm.astype(np.uint16), '16UC1', stamp, frame_id)
    if encoding == '32FC1':
        return numpy_to_image(np.where(invalid, np.nan, d).astype(np.float32), '32FC1', stamp, frame_id)
    raise ConversionError(f"'{encoding}' is not a depth encoding (16UC1, 32FC1)")


def compressed_to_numpy(msg: CompressedImage) -> tuple[np.ndarray, str]:
    """Decode a CompressedImage; returns (array, encoding) with colour as rgb8, 16-bit depth as 16UC1 and
    compressedDepth 32FC1 (quantised inverse depth) as 32FC1 metres, NaN where invalid."""
    data = bytes(msg.data)
    fmt = msg.format.lower()
    header = None
    if 'compresseddepth' in fmt and not data.startswith(PNG_MAGIC):
        if len(data) <= _DEPTH_HEADER.size:
            raise ConversionError('compressedDepth message too short for its header')
        header, data = _DEPTH_HEADER.unpack(data[:_DEPTH_HEADER.size]), data[_DEPTH_HEADER.size:]
    if not (data.startswith(PNG_MAGIC) or data.startswith(b'\xff\xd8')):
        raise ConversionError(f"compressed image with format '{msg.format}' is neither PNG nor JPEG")
    arr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if arr is None:
        raise ConversionError(f"could not decode compressed image (format '{msg.format}')")
    if arr.dtype == np.uint16 and arr.ndim == 2 and fmt.startswith('32fc1'):
        if header is None:
            raise ConversionError('32FC1 compressedDepth without its quantisation header')
        _, a, b = header
        depth = np.full(arr.shape, np.nan, np.float32)
        valid = arr > 0
        depth[valid] = a / (arr[valid].astype(np.float32) - b)
        return depth, '32FC1'
    if arr.dtype == np.uint16 and arr.ndim == 2:
        return arr, '16UC1'
    if arr.dtype != np.uint8:
        raise ConversionError(f'unsupported decoded pixel type {arr.dtype} (format {msg.format})')
    if arr.ndim == 2:
        return np.repeat(arr[..., None], 3, axis=2), 'rgb8'
    if arr.shape[2] == 4:
        arr = arr[..., :3]
    return np.ascontiguousarray(arr[..., ::-1]), 'rgb8'


def numpy_to_compressed(arr: np.ndarray, fmt: str = 'jpeg', stamp=None, frame_id: str = '',
                        jpeg_quality: int = 95) -> CompressedImage:
    """rgb8 HxWx3 -> png/jpeg CompressedImage; uint16 HxW depth (mm) -> '16UC1; compressedDepth png';
    float32 HxW depth (m, non-finite or <= 0 invalid) -> '32FC1; compressedDepth png' (inverse depth)."""
    arr = np.asarray(arr)
    msg = CompressedImage()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    if arr.dtype == np.uint16 and arr.ndim == 2:
        ok, buf = cv2.imencode('.png', arr, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        msg.format = '16UC1; compressedDepth png'
        payload = _DEPTH_HEADER.pack(0, 0.0, 0.0) + buf.tobytes()
    elif arr.dtype == np.float32 and arr.ndim == 2:
        a = _INVERSE_DEPTH_A
        b = 1.0 - a / _INVERSE_DEPTH_MAX_M
        valid = np.isfinite(arr) & (arr > 0) & (arr <= _INVERSE_DEPTH_MAX_M)
        inv = np.zeros(arr.shape, np.uint16)
        inv[valid] = np.clip(np.rint(a / arr[valid] + b), 1, 65535).astype(np.uint16)
        ok, buf = cv2.imencode('.png', inv, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        msg.format = '32FC1; compressedDepth png'
        payload = _DEPTH_HEADER.pack(0, a, b) + buf.tobytes()
    elif arr.dtype == np.uint8 and arr.ndim == 3 and arr.shape[2] == 3:
        if fmt not in ('png', 'jpeg'):
            raise ConversionError(f"unsupported compression '{fmt}' (png, jpeg)")
        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)] if fmt == 'jpeg' else []
        ok, buf = cv2.imencode('.jpg' if fmt == 'jpeg' else '.png', arr[..., ::-1], params)
        msg.format = f'rgb8; {fmt} compressed bgr8'
        payload = buf.tobytes()
    else:
        raise ConversionError(f'cannot compress an array of shape {arr.shape} and dtype {arr.dtype}')
    if not ok:
        raise ConversionError('OpenCV failed to encode the image')
    msg.data = payload
    return msg


def message_to_rgb(msg: Image | CompressedImage) -> np.ndarray:
    """HxWx3 uint8 RGB from a raw or compressed colour message (16-bit PNG colour keeps its high byte)."""
    if isinstance(msg, CompressedImage):
        arr, enc = compressed_to_numpy(msg)
        if enc == '32FC1':
            raise ConversionError(f"compressed image with format '{msg.format}' is depth, not colour")
        return arr if enc == 'rgb8' else np.repeat((arr >> 8).astype(np.uint8)[..., None], 3, axis=2)
    return image_to_rgb(msg)


def message_to_depth(msg: Image | CompressedImage) -> np.ndarray:
    """Float32 metres, 0 where invalid, from a raw or compressed depth message."""
    if isinstance(msg, CompressedImage):
        arr, enc = compressed_to_numpy(msg)
        return depth_to_metres(arr, enc)
    return image_to_depth(msg)
