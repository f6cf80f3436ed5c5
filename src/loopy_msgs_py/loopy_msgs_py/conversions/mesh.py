"""A triangle mesh as visualization_msgs/Marker TRIANGLE_LIST (what RViz and Foxglove draw): three points per
triangle, one colour per point, serialized straight from the arrays.

A Marker's ``points`` and ``colors`` are sequences of messages, which rclpy only takes as Python objects: the
bundled bag's 380k-triangle mesh made 1.1M Point and 1.1M ColorRGBA objects, 550 MB and 6 s in the mapper
(its peak memory). The CDR of a sequence of Points is its length and then x, y, z float64 per point (and
float32 r, g, b, a per colour), so the arrays are written into the bytes of a one-point Marker that rclpy
serialized itself; ``Publisher.publish`` takes serialized bytes. Hand-written because nothing here writes
nested sequences from arrays."""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from rclpy.serialization import serialize_message
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker

_POINT = (1.0e-300, -2.0e-300, 3.0e-300)          # marks where the one point's x, y, z lie in the bytes
_COLOR = (1.0e-30, -2.0e-30, 3.0e-30, -4.0e-30)     # ... and its colour's r, g, b, a


def mesh_marker_cdr(vertices: np.ndarray, triangles: np.ndarray, colors: np.ndarray | None, frame_id: str,
                    stamp: Time, ns: str = 'mesh') -> bytes:
    """The serialized Marker of vertices (N, 3) in m, triangles (M, 3) vertex indices, colors (N, 3) in
    [0, 1] or None (grey), for ``Publisher.publish``."""
    m = Marker()
    m.header.frame_id, m.header.stamp = frame_id, stamp
    m.ns, m.id, m.type, m.action = ns, 0, Marker.TRIANGLE_LIST, Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = 1.0
    m.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
    m.points = [Point(x=_POINT[0], y=_POINT[1], z=_POINT[2])]
    m.colors = [ColorRGBA(r=_COLOR[0], g=_COLOR[1], b=_COLOR[2], a=_COLOR[3])]
    one = serialize_message(m)
    p = one.find(np.array(_POINT, '<f8').tobytes())
    c = one.find(np.array(_COLOR, '<f4').tobytes())
    one_count = np.uint32(1).tobytes()
    count_at = p - 4 if one[p - 4:p] == one_count else p - 8        # a count, then padding to 8 bytes or none
    if p < 0 or one[count_at:count_at + 4] != one_count or one[p + 24:c] != one_count:
        raise RuntimeError('unexpected Marker CDR layout (not little-endian CDR?)')
    corners = np.asarray(triangles, np.int64).reshape(-1)
    n = np.uint32(len(corners)).tobytes()
    xyz = np.ascontiguousarray(np.asarray(vertices, '<f8')[corners]).tobytes()
    if colors is None or len(colors) == 0:
        rgba = np.full((len(corners), 4), 0.7, '<f4')
    else:
        rgba = np.empty((len(corners), 4), '<f4')
        rgba[:, :3] = np.asarray(colors)[corners]
    rgba[:, 3] = 1.0
    # the suffix moves by 40 (n - 1) bytes, a multiple of 8, so its alignment padding stays right
    return b''.join((one[:count_at], n, one[count_at + 4:p], xyz, n, rgba.tobytes(), one[c + 16:]))
