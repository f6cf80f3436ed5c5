"""The neural submap model on the wire: points and features as PointCloud2, decoder tensors as
Float32MultiArray. Plain typed arrays only (never pickles), so any reader can decode them.

PointCloud2 fields: x, y, z, r_query (FLOAT32) and f_geo, f_col (FLOAT32, count = feature dim).

Float32MultiArray layout: ``data`` is every tensor flattened and concatenated; ``layout.dim[0]`` is a header
(label ``model_stamp_ns=<ns>;frame_id=<frame>``, size 0) that pairs the decoders with the cloud published at
the same time (std_msgs arrays carry no header); each further dim is one tensor: label
``<name>:<d0>x<d1>...``, size = its element count, stride = its offset in ``data``.
"""
from __future__ import annotations

import numpy as np
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Float32MultiArray, MultiArrayDimension

from . import ConversionError
from .pointcloud import cloud_to_structured, structured_to_cloud

CLOUD_FIELDS = ('positions', 'r_query', 'f_geo', 'f_col')


def cloud_state_to_msg(state: dict[str, np.ndarray], frame_id: str, stamp=None) -> PointCloud2:
    pos = np.asarray(state['positions'], np.float32)
    dim = np.asarray(state['f_geo']).shape[1]
    arr = np.empty(len(pos), dtype=[('x', '<f4'), ('y', '<f4'), ('z', '<f4'), ('r_query', '<f4'),
                                    ('f_geo', '<f4', (dim,)), ('f_col', '<f4', (dim,))])
    arr['x'], arr['y'], arr['z'] = pos[:, 0], pos[:, 1], pos[:, 2]
    arr['r_query'] = state['r_query']
    arr['f_geo'], arr['f_col'] = state['f_geo'], state['f_col']
    return structured_to_cloud(arr, frame_id, stamp)


def msg_to_cloud_state(msg: PointCloud2) -> dict[str, np.ndarray]:
    arr = cloud_to_structured(msg)
    missing = {'x', 'y', 'z', 'r_query', 'f_geo', 'f_col'} - set(arr.dtype.names or ())
    if missing:
        raise ConversionError(f'model cloud lacks fields {sorted(missing)}')
    f_geo = np.asarray(arr['f_geo'], np.float32)
    f_col = np.asarray(arr['f_col'], np.float32)
    if f_geo.ndim != 2 or f_geo.shape != f_col.shape:
        raise ConversionError(f'feature fields have shapes {f_geo.shape} and {f_col.shape}')
    pos = np.stack([arr['x'], arr['y'], arr['z']], 1).astype(np.float32)
    r_query = np.asarray(arr['r_query'], np.float32)
    if not all(np.all(np.isfinite(a)) for a in (pos, r_query, f_geo, f_col)):
        raise ConversionError('model cloud holds non-finite values')
    if np.any(r_query <= 0):
        raise ConversionError('model cloud has points with a query radius <= 0')
    return {'positions': pos, 'r_query': r_query, 'f_geo': f_geo, 'f_col': f_col}


def tensors_to_multiarray(tensors: dict[str, np.ndarray], stamp_ns: int, frame_id: str = '') -> Float32MultiArray:
    msg = Float32MultiArray()
    dims = [MultiArrayDimension(label=f'model_stamp_ns={int(stamp_ns)};frame_id={frame_id}', size=0, stride=0)]
    flat, offset = [], 0
    for name, t in tensors.items():
        a = np.asarray(t, np.float32)
        shape = 'x'.join(str(s) for s in a.shape) or 'scalar'
        dims.append(MultiArrayDimension(label=f'{name}:{shape}', size=a.size, stride=offset))
        flat.append(a.reshape(-1))
        offset += a.size
    msg.layout.dim = dims
    msg.data = np.concatenate(flat).astype(np.float32) if flat else np.zeros(0, np.float32)
    return msg


def multiarray_to_tensors(msg: Float32MultiArray) -> tuple[int, str, dict[str, np.ndarray]]:
    """(model stamp in ns, frame id, tensors) of a decoders message."""
    if not msg.layout.dim or not msg.layout.dim[0].label.startswith('model_stamp_ns='):
        raise ConversionError('decoders message has no model_stamp_ns header dimension')
    head = dict(kv.split('=', 1) for kv in msg.layout.dim[0].label.split(';') if '=' in kv)
    try:
        stamp_ns = int(head['model_stamp_ns'])
    except (KeyError, ValueError) as exc:
        raise ConversionError(f'bad decoders header {msg.layout.dim[0].label!r}') from exc
    data = np.asarray(msg.data, np.float32)
    out = {}
    for d in msg.layout.dim[1:]:
        name, _, shape = d.label.rpartition(':')
        parts = shape.split('x')
        if not name or not (shape == 'scalar' or all(p.isdigit() for p in parts)):
            raise ConversionError(f'decoder tensor label {d.label!r} is not name:shape (e.g. w:32x4)')
        dims = () if shape == 'scalar' else tuple(int(p) for p in parts)
        if int(np.prod(dims)) != d.size or d.stride + d.size > len(data):
            raise ConversionError(f'decoder tensor {name} of shape {dims} does not fit the data')
        out[name] = data[d.stride:d.stride + d.size].reshape(dims).copy()
    if not all(np.all(np.isfinite(v)) for v in out.values()):
        raise ConversionError('decoder tensors hold non-finite values')
    return stamp_ns, head.get('frame_id', ''), out
