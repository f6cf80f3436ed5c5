"""A triangle mesh as visualization_msgs/Marker TRIANGLE_LIST (what RViz and Foxglove draw): three points per
triangle, one colour per point."""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker


def mesh_to_marker(vertices: np.ndarray, triangles: np.ndarray, colors: np.ndarray | None, frame_id: str,
                   stamp: Time, ns: str = 'mesh') -> Marker:
    """vertices (N, 3) in m, triangles (M, 3) vertex indices, colors (N, 3) in [0, 1] or None (grey)."""
    m = Marker()
    m.header.frame_id, m.header.stamp = frame_id, stamp
    m.ns, m.id, m.type, m.action = ns, 0, Marker.TRIANGLE_LIST, Marker.ADD
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = 1.0
    m.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
    corners = np.asarray(triangles, np.int64).reshape(-1)
    m.points = [Point(x=x, y=y, z=z) for x, y, z in np.asarray(vertices, np.float64)[corners].tolist()]
    rgb = np.full((len(corners), 3), 0.7) if colors is None or len(colors) == 0 else np.asarray(colors)[corners]
    m.colors = [ColorRGBA(r=r, g=g, b=b, a=1.0) for r, g, b in rgb.astype(np.float64).tolist()]
    return m
