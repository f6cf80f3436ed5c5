"""RGB-D rendering of a Room with Open3D's RaycastingScene (exact depth, no rasterisation error)."""
from __future__ import annotations

import numpy as np
import open3d as o3d

from ..camera_model import Intrinsics
from .room import Room


class RoomRenderer:
    def __init__(self, room: Room, intrinsics: Intrinsics):
        self.room, self.intr = room, intrinsics
        self.scene = o3d.t.geometry.RaycastingScene()
        self.geometry_to_object = {}
        for k, obj in enumerate(room.objects):
            gid = self.scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(obj.mesh))
            self.geometry_to_object[gid] = k
        self.dirs_cam = intrinsics.pixel_rays().reshape(-1, 3)

    def cast(self, T_wc: np.ndarray, dirs_cam: np.ndarray | None = None) -> dict[str, np.ndarray]:
        dirs_cam = self.dirs_cam if dirs_cam is None else dirs_cam
        d = dirs_cam @ T_wc[:3, :3].T
        o = np.broadcast_to(T_wc[:3, 3], d.shape)
        ans = self.scene.cast_rays(o3d.core.Tensor(np.hstack([o, d]).astype(np.float32)), nthreads=0)
        return {k: ans[k].numpy() for k in ('t_hit', 'geometry_ids', 'primitive_normals')} | {'dirs': d, 'o': o}

    def render(self, T_wc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb uint8 HxWx3, depth float32 metres HxW (0 = no hit), cos of incidence angle HxW)."""
        h, w = self.intr.height, self.intr.width
        r = self.cast(T_wc)
        t = r['t_hit']
        hit = np.isfinite(t)
        depth = np.where(hit, t, 0.0).astype(np.float32)  # z = 1 directions: t is the z-depth
        rgb = np.zeros((h * w, 3))
        pts = r['o'][hit] + r['dirs'][hit] * t[hit, None]
        normals = r['primitive_normals'][hit]
        objects = np.vectorize(self.geometry_to_object.get)(r['geometry_ids'][hit])
        rgb[hit] = self.room.shade(pts, normals, objects)
        d_unit = r['dirs'][hit] / np.linalg.norm(r['dirs'][hit], axis=1, keepdims=True)
        cos_inc = np.zeros(h * w, np.float32)
        cos_inc[hit] = np.abs((normals * d_unit).sum(axis=1))
        return ((rgb * 255 + 0.5).astype(np.uint8).reshape(h, w, 3), depth.reshape(h, w),
                cos_inc.reshape(h, w))
