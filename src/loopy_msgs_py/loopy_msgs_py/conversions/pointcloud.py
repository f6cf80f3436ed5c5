"""sensor_msgs/PointCloud2 <-> structured numpy arrays.

Multi-count fields map to numpy sub-arrays: a PointField ``f_geo`` FLOAT32 with count 32 is the structured
field ``('f_geo', '<f4', (32,))``, so a neural point carries its feature vectors in one message. Colour follows
the PCL convention: a FLOAT32 field ``rgb`` whose bytes are 0x00RRGGBB.
"""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

from . import ConversionError

_DTYPES = {
    PointField.INT8: np.int8, PointField.UINT8: np.uint8, PointField.INT16: np.int16,
    PointField.UINT16: np.uint16, PointField.INT32: np.int32, PointField.UINT32: np.uint32,
    PointField.FLOAT32: np.float32, PointField.FLOAT64: np.float64,
}
_DATATYPES = {np.dtype(v).newbyteorder('<'): k for k, v in _DTYPES.items()}


def cloud_dtype(msg: PointCloud2) -> np.dtype:
    """The structured dtype that the message's fields describe (itemsize = point_step)."""
    names, formats, offsets = [], [], []
    order = '>' if msg.is_bigendian else '<'
    for f in msg.fields:
        if f.datatype not in _DTYPES:
            raise ConversionError(f"field '{f.name}' has unknown PointField datatype {f.datatype}")
        if f.count < 1:
            raise ConversionError(f"field '{f.name}' has count {f.count}")
        base = np.dtype(_DTYPES[f.datatype]).newbyteorder(order)
        if f.offset + base.itemsize * f.count > msg.point_step:
            raise ConversionError(f"field '{f.name}' (offset {f.offset}, count {f.count}) exceeds "
                                  f'point_step {msg.point_step}')
        names.append(f.name)
        formats.append(base if f.count == 1 else (base, (f.count,)))
        offsets.append(f.offset)
    if len(set(names)) != len(names):
        raise ConversionError(f'duplicate field names in {names}')
    return np.dtype({'names': names, 'formats': formats, 'offsets': offsets, 'itemsize': msg.point_step})


def cloud_to_structured(msg: PointCloud2) -> np.ndarray:
    """A flat (N,) structured array copy of the cloud (height*width points)."""
    if msg.point_step <= 0 and msg.width * msg.height > 0:
        raise ConversionError(f'point_step {msg.point_step} for a non-empty cloud')
    dtype = cloud_dtype(msg)
    n = int(msg.width) * int(msg.height)
    if msg.height > 0 and msg.row_step != msg.width * msg.point_step:
        raise ConversionError(f'row_step {msg.row_step} != width*point_step = {msg.width * msg.point_step}')
    if len(msg.data) != n * msg.point_step:
        raise ConversionError(f'cloud data has {len(msg.data)} bytes, expected {n * msg.point_step}')
    arr = np.frombuffer(msg.data, dtype=dtype, count=n).copy()
    packed = np.dtype({'names': dtype.names, 'formats': [dtype.fields[k][0].newbyteorder('=')
                                                        for k in dtype.names]})
    out = np.empty(n, dtype=packed)
    for k in dtype.names:
        out[k] = arr[k]
    return out


def structured_to_cloud(arr: np.ndarray, frame_id: str = 'map', stamp=None) -> PointCloud2:
    """(N,) structured array -> unorganised PointCloud2 (height 1); sub-array fields become count > 1."""
    arr = np.asarray(arr)
    if arr.dtype.names is None or arr.ndim != 1:
        raise ConversionError('expected a 1-D structured array')
    fields, names, formats, offset = [], [], [], 0
    for name in arr.dtype.names:
        sub = arr.dtype.fields[name][0]
        base, shape = (sub.subdtype if sub.subdtype else (sub, ()))
        base = base.newbyteorder('<')
        if base not in _DATATYPES or len(shape) > 1:
            raise ConversionError(f"field '{name}' of type {sub} has no PointField equivalent")
        count = int(shape[0]) if shape else 1
        fields.append(PointField(name=name, offset=offset, datatype=_DATATYPES[base], count=count))
        names.append(name)
        formats.append(base if count == 1 else (base, (count,)))
        offset += base.itemsize * count
    packed = np.empty(arr.shape[0], dtype=np.dtype({'names': names, 'formats': formats}))
    for name in names:
        packed[name] = arr[name]
    msg = PointCloud2()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = 1, int(arr.shape[0])
    msg.fields = fields
    msg.is_bigendian = False
    msg.point_step = offset
    msg.row_step = offset * int(arr.shape[0])
    msg.is_dense = True
    msg.data = packed.tobytes()
    return msg


def pack_rgb(rgb_u8: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb_u8, dtype=np.uint32)
    return ((rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]).astype(np.uint32).view(np.float32)


def unpack_rgb(rgb_f32: np.ndarray) -> np.ndarray:
    v = np.ascontiguousarray(rgb_f32, dtype=np.float32).view(np.uint32)
    return np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], axis=1).astype(np.uint8)


def xyz_rgb_to_cloud(xyz: np.ndarray, rgb_u8: np.ndarray | None = None, frame_id: str = 'map',
                     stamp=None, extra: dict[str, np.ndarray] | None = None) -> PointCloud2:
    """Points (N,3) with optional colours (N,3 uint8) and extra per-point arrays (N,) or (N,C)."""
    xyz = np.asarray(xyz, dtype=np.float32)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ConversionError(f'xyz must be (N, 3), got {xyz.shape}')
    fmt = [('x', '<f4'), ('y', '<f4'), ('z', '<f4')]
    if rgb_u8 is not None:
        fmt.append(('rgb', '<f4'))
    extra = extra or {}
    for k, v in extra.items():
        v = np.asarray(v)
        if v.shape[0] != xyz.shape[0]:
            raise ConversionError(f"extra field '{k}' has {v.shape[0]} rows for {xyz.shape[0]} points")
        fmt.append((k, v.dtype.newbyteorder('<'), v.shape[1:]) if v.ndim > 1 else (k, v.dtype.newbyteorder('<')))
    arr = np.empty(xyz.shape[0], dtype=fmt)
    arr['x'], arr['y'], arr['z'] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    if rgb_u8 is not None:
        rgb_u8 = np.asarray(rgb_u8)
        if rgb_u8.shape != xyz.shape:
            raise ConversionError(f'rgb must be (N, 3) like xyz, got {rgb_u8.shape}')
        arr['rgb'] = pack_rgb(rgb_u8)
    for k, v in extra.items():
        arr[k] = v
    return structured_to_cloud(arr, frame_id, stamp)


def cloud_to_xyz_rgb(msg: PointCloud2) -> tuple[np.ndarray, np.ndarray | None]:
    arr = cloud_to_structured(msg)
    for k in ('x', 'y', 'z'):
        if k not in arr.dtype.names:
            raise ConversionError(f"cloud has no '{k}' field")
    xyz = np.stack([arr['x'], arr['y'], arr['z']], axis=1).astype(np.float32)
    rgb = unpack_rgb(arr['rgb']) if 'rgb' in arr.dtype.names else None
    return xyz, rgb
