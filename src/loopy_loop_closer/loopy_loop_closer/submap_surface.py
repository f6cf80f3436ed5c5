"""Per-submap TSDF fusion (paper Sec. 3.2, loop edge constraints): the frames of a submap fused in its own
frame, so a correction never invalidates them, and a uniformly sampled surface for registration (the
marching-cubes vertices). 5/512 m voxels and 4 cm truncation by default, as the paper."""
from __future__ import annotations

import numpy as np
import open3d as o3d

from loopy_msgs_py.camera_model import Intrinsics
from loopy_msgs_py.tsdf import TSDFVolume


class SubmapSurface:
    def __init__(self, voxel_size: float = 5.0 / 512, truncation: float = 0.04, depth_max: float = 6.0):
        # 12,000 blocks of 8^3 voxels up front: a submap's frames touch about 3,500 of them, and growing the
        # grid from a small start cost 0.7 s per submap (a rehash on the second frame)
        self.volume = TSDFVolume(voxel_size, truncation, depth_max, block_count=12000)

    @property
    def frames(self) -> int:
        return self.volume.frames

    def integrate(self, depth_m: np.ndarray, intr: Intrinsics, T_wc: np.ndarray) -> None:
        self.volume.integrate(depth_m, intr, T_wc)

    def point_cloud(self) -> o3d.geometry.PointCloud:
        """The fused surface's vertices with normals (empty before any frame)."""
        mesh = self.volume.mesh()
        pcd = o3d.geometry.PointCloud(mesh.vertices)
        if len(pcd.points):
            mesh.compute_vertex_normals()
            pcd.normals = mesh.vertex_normals
        return pcd
