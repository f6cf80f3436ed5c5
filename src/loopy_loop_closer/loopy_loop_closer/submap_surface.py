"""Per-submap TSDF fusion (paper Sec. 3.2, loop edge constraints): the depth frames of a submap fused in its
own frame, so a correction never invalidates them, and a uniformly sampled surface for registration.

Open3D's tensor VoxelBlockGrid (the legacy ScalableTSDFVolume extracts nothing in open3d 0.20); 5/512 m
voxels and 4 cm truncation by default, as the paper. Colour is fused too: open3d 0.20's extraction fails on
a grid without a colour attribute. Extraction keeps voxels seen more than ``weight_threshold`` times (strictly
more: a single frame has weight 1).
"""
from __future__ import annotations

import numpy as np
import open3d as o3d
import open3d.core as o3c

from loopy_msgs_py.camera_model import Intrinsics


class SubmapSurface:
    def __init__(self, voxel_size: float = 5.0 / 512, truncation: float = 0.04, depth_max: float = 6.0,
                 block_count: int = 20000):
        self.voxel_size, self.truncation, self.depth_max = voxel_size, truncation, depth_max
        self.grid = o3d.t.geometry.VoxelBlockGrid(('tsdf', 'weight', 'color'), (o3c.float32,) * 3, ((1,), (1,), (3,)),
                                                  voxel_size, 16, block_count, o3c.Device('CPU:0'))
        self.frames = 0

    def integrate(self, depth_m: np.ndarray, rgb_u8: np.ndarray, intr: Intrinsics, T_wc: np.ndarray) -> None:
        """One RGB-D frame (depth in metres, 0 invalid) at camera-to-submap pose T_wc."""
        depth = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(np.nan_to_num(depth_m).astype(np.float32))))
        color = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(rgb_u8, np.float32) / 255.0))
        K = o3c.Tensor(intr.K.astype(np.float64))
        extrinsic = o3c.Tensor(np.linalg.inv(T_wc).astype(np.float64))
        blocks = self.grid.compute_unique_block_coordinates(depth, K, extrinsic, 1.0, self.depth_max)
        self.grid.integrate(blocks, depth, color, K, K, extrinsic, 1.0, self.depth_max,
                            self.truncation / self.voxel_size)
        self.frames += 1

    def point_cloud(self, weight_threshold: float = 1.5) -> o3d.geometry.PointCloud:
        """Marching-cubes vertices of the fused surface (uniform on the surface), with normals; a submap
        of fewer than 3 frames keeps every observed voxel."""
        if self.frames == 0:
            return o3d.geometry.PointCloud()
        threshold = weight_threshold if self.frames >= 3 else 0.5
        mesh = self.grid.extract_triangle_mesh(threshold).to_legacy()
        pcd = o3d.geometry.PointCloud(mesh.vertices)
        if len(pcd.points):
            mesh.compute_vertex_normals()
            pcd.normals = mesh.vertex_normals
        return pcd
