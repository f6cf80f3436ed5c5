"""The mapper's state over a stream: the submaps, the mapping schedule, and what it publishes and saves.

ROS-free: the node hands it tracked frames (images + pose in the active submap's frame + whether the frame
is a global keyframe) in stamp order; it maps the scheduled ones into the active submap.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import open3d as o3d
import torch
from safetensors.numpy import save as safetensors_bytes

from loopy_msgs_py.camera_model import Intrinsics
from loopy_msgs_py.evaluation.trajectory_metrics import write_tum_trajectory
from loopy_msgs_py.mapping_schedule import FrameSchedule
from loopy_msgs_py.output_files import write_bytes, write_image, write_point_cloud, write_text, write_triangle_mesh
from loopy_msgs_py.slam_config import SlamConfig

from .checkpoint import submap_arrays
from .decoders import decoders_for, mapping_dtype
from .frame import prepare_frame
from .finalize import StoredFrame, color_vertices, fuse_submaps, image_quality, mesh_from_depth, refine, render_views
from .mapping import preload_optimizer_runtime
from .neural_point_cloud import NeuralPointCloud
from .rendering import point_colors
from .submap import Submap, SubmapSet


class MappingSession:
    def __init__(self, cfg: SlamConfig):
        self.cfg = cfg
        mapping_dtype(cfg.mapping.precision, cfg.device)     # a bad setting is refused at start, not at frame 0
        preload_optimizer_runtime()
        torch.manual_seed(cfg.seed)
        self.decoders = decoders_for(cfg)
        self.submaps = SubmapSet(cfg, self.decoders)
        self.frames = 0
        self.mapped = 0
        self._colors: dict[int, np.ndarray] = {}      # colours of completed submaps (they no longer change)
        self.stored: list[StoredFrame] = []            # mesh views, global keyframes and held-back frames
        self.keyframe_indices: set[int] = set()
        self._held_window = -1                         # the last quality window a frame was held back in
        self.final: NeuralPointCloud | None = None     # the fused, refined global cloud after finalize()

    def add_frame(self, stamp_ns: int, rgb: np.ndarray, depth: np.ndarray, intr: Intrinsics, T_local: np.ndarray,
                  schedule: FrameSchedule, submap_id: int | None = None) -> dict | None:
        """Map the frame if the tracker's schedule says so; returns the mapping info, or None when not mapped.
        A frame of a submap beyond the active one starts it even when the frame that did was lost."""
        index = schedule.index
        self.frames += 1
        active = self.submaps.active
        new_submap = schedule.new_submap or active is None or (submap_id is not None and submap_id > active.id)
        mapping = schedule.mapping or new_submap
        held_back = self.is_held_back(index, mapping)
        if new_submap or index % self.cfg.mapping.mesh_every == 0 or held_back:
            sid = (active.id + 1 if new_submap else active.id) if active else 0
            self.stored.append(StoredFrame(index, rgb, depth, intr, sid, T_local.copy(), held_back))
            if new_submap:
                self.keyframe_indices.add(index)
        if active is not None and not new_submap:
            active.frames.append((stamp_ns, T_local.copy()))
        if not mapping:
            return None
        pf = prepare_frame(rgb, depth, intr, self.cfg.points, self.cfg.device)
        if new_submap:
            if active is not None:
                self._colors[active.id] = point_colors(active.cloud, self.decoders)
            active = self.submaps.start(pf, T_local, index, stamp_ns * 1e-9)
            active.frames.append((stamp_ns, T_local.copy()))
        iters = self.cfg.mapping.first_iters if self.mapped == 0 else self.cfg.mapping.iters
        with torch.enable_grad():
            info = active.mapper.map(pf, T_local, index, iters=iters,
                                     is_keyframe=schedule.keyframe or new_submap)
        self.mapped += 1
        active.windows.append(info['window'])
        info.update(submap=active.id, inherited=len(active.inherited), iters=iters)
        return info

    def is_held_back(self, index: int, mapping: bool) -> bool:
        """One unmapped frame per quality_every frames: the first at or after the middle between the mapped
        quality views (a global keyframe there is mapped, and the frame after it stands in)."""
        q = max(self.cfg.mapping.quality_every, 2)
        window = index // q
        if mapping or index % q < min(q // 2 + 1, q - 1) or window == self._held_window:
            return False
        self._held_window = window
        return True

    def map_pose(self, f: StoredFrame) -> np.ndarray:
        return self.submaps.submaps[f.submap_id].correction @ f.T_local

    def finalize(self, progress=lambda text: None) -> tuple:
        """Fusion, refinement, depth renders every mesh_every-th frame, the mesh, and colour renders of the
        quality views (psnr_db / ssim / render_depth_l1_m on held-back frames, ``*_mapped`` on mapped ones);
        returns (mesh, stats, renders, views) with the quality views' renders. ``progress`` hears each stage."""
        mc = self.cfg.mapping
        t0 = time.monotonic()
        fused, stats = fuse_submaps(self.submaps.submaps)
        stats['fusion_s'] = time.monotonic() - t0
        progress(f'fused {stats["points_before_fusion"]} -> {stats["points_after_fusion"]} points '
                 f'({stats["fusion_s"]:.1f} s); refining')
        views = [(f, self.map_pose(f)) for f in self.stored if f.index % mc.mesh_every == 0 and not f.held_back]
        mapped_q = [v for v in views if v[0].index % mc.quality_every == 0]
        held_q = [(f, self.map_pose(f)) for f in self.stored if f.held_back]
        keyframes = [(f, self.map_pose(f)) for f in self.stored if f.index in self.keyframe_indices]
        t0 = time.monotonic()
        before = image_quality(render_views(fused, self.decoders, self.cfg, held_q), held_q)
        stats['render_s_per_view'] = (time.monotonic() - t0) / max(len(held_q), 1)
        t0 = time.monotonic()
        stats['refine_loss'] = refine(fused, self.decoders, self.cfg, keyframes, mc.refine_iters,
                                      np.random.default_rng(self.cfg.seed))
        stats['refine_s'] = time.monotonic() - t0
        progress(f'refined ({stats["refine_s"]:.1f} s); rendering the quality views')
        t0 = time.monotonic()
        held_r = render_views(fused, self.decoders, self.cfg, held_q)
        mapped_r = render_views(fused, self.decoders, self.cfg, mapped_q)
        stats.update(image_quality(held_r, held_q))
        stats.update(image_quality(mapped_r, mapped_q, '_mapped'))
        stats.update(psnr_db_before_refinement=before.get('psnr_db', float('nan')),
                     ssim_before_refinement=before.get('ssim', float('nan')), quality_s=time.monotonic() - t0,
                     refine_iters=mc.refine_iters, refine_keyframes=len(keyframes), views=len(views),
                     held_back_views=len(held_q), mapped_views=len(mapped_q))
        progress(f'quality views rendered ({stats["quality_s"]:.1f} s); meshing {len(views)} depth renders')
        t0 = time.monotonic()
        rendered = {v[0].index: r for v, r in zip(mapped_q, mapped_r)}
        rest = [v for v in views if v[0].index not in rendered]
        rendered.update({v[0].index: r for v, r in zip(rest, render_views(fused, self.decoders, self.cfg, rest,
                                                                            with_color=False))})
        mesh = mesh_from_depth([rendered[f.index] for f, _ in views], views, mc.mesh_voxel)
        color_vertices(mesh, fused, self.decoders)
        stats['mesh_s'] = time.monotonic() - t0
        stats.update(mesh_voxel_m=mc.mesh_voxel, mesh_vertices=len(mesh.vertices))
        self.final = fused
        return mesh, stats, held_r + mapped_r, held_q + mapped_q

    def submap_colors(self, sub: Submap) -> np.ndarray:
        if sub is not self.submaps.active and sub.id in self._colors:
            return self._colors[sub.id]
        return point_colors(sub.cloud, self.decoders)

    def map_cloud(self, active_colors: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """All submaps' points in ``map`` (through their corrections) and their colours (the active
        submap's may be passed in when the caller already decoded them)."""
        subs = self.submaps.submaps
        if not subs:
            return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)
        colors = [active_colors if s is self.submaps.active and active_colors is not None else self.submap_colors(s)
                  for s in subs]
        return np.concatenate([s.points_in_map() for s in subs]), np.concatenate(colors)

    def trajectory(self) -> tuple[list[float], list[np.ndarray]]:
        """Every mapped-stream frame's pose in map under the current corrections."""
        poses = {stamp: s.correction @ T for s in self.submaps.submaps for stamp, T in s.frames}
        stamps = sorted(poses)
        return [t * 1e-9 for t in stamps], [poses[t] for t in stamps]

    def save(self, out: Path) -> Path:
        """Every submap, the decoders and (after finalize) the fused global model as safetensors (plain typed
        arrays), plus an index."""
        out.mkdir(parents=True, exist_ok=True)
        self.decoders.save(out / 'decoders.safetensors')
        if self.final is not None:
            write_bytes(out / 'model.safetensors',
                        safetensors_bytes({k: np.ascontiguousarray(v) for k, v in self.final.state().items()}))
        index = []
        for s in self.submaps.submaps:
            name = f'submap_{s.id:03d}.safetensors'
            write_bytes(out / name, safetensors_bytes(submap_arrays(s)))
            index.append({'id': s.id, 'file': name, 'points': len(s.cloud), 'keyframe_index': s.keyframe_index,
                          'keyframe_stamp': s.keyframe_stamp, 'frames': len(s.frames),
                          'local_keyframes': s.local_keyframe_count(), 'windows': s.windows})
        write_text(out / 'submaps.json', json.dumps({'submaps': index, 'frames': self.frames, 'mapped': self.mapped},
                                                   indent=2) + '\n')
        return out

    def write_outputs(self, out: Path, mesh: o3d.geometry.TriangleMesh | None = None) -> str:
        """The model (save), map.ply (every submap's points in map), mesh.ply when given, trajectory.txt;
        returns what was written, for the log."""
        self.save(out)
        xyz, rgb = self.map_cloud()
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz.astype(np.float64)))
        pcd.colors = o3d.utility.Vector3dVector(rgb.astype(np.float64) / 255.0)
        write_point_cloud(out / 'map.ply', pcd)
        if mesh is not None:
            write_triangle_mesh(out / 'mesh.ply', mesh)
        stamps, poses = self.trajectory()
        if stamps:
            write_tum_trajectory(out / 'trajectory.txt', stamps, poses)
        return (f'{len(self.submaps.submaps)} submaps, map.ply ({len(xyz)} points)'
                + (', mesh.ply' if mesh is not None else '') + ', trajectory.txt')

    def write_finalize(self, out: Path, stats: dict, renders, views) -> None:
        """finalize.json and the end-of-capture renders beside their input frames."""
        out.mkdir(parents=True, exist_ok=True)
        write_text(out / 'finalize.json', json.dumps(stats, indent=2) + '\n')
        rdir = out / 'renders'
        rdir.mkdir(exist_ok=True)
        for (_, color, _), (f, _) in zip(renders, views):
            write_image(rdir / f'{f.index:05d}.png', color[..., ::-1])
            write_image(rdir / f'{f.index:05d}_input.png', f.rgb[..., ::-1])
