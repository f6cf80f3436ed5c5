"""Submaps (paper Sec. 3.1): one neural point cloud per global keyframe, corrected rigidly by loop closure.

A new submap starts when the camera has moved more than theta or turned more than sigma from the active
submap's global keyframe. It is seeded with the previous submap's points that the new keyframe sees
(projected into its depth image), with their features; which point came from which is kept, since feature
fusion at the end of the capture averages exactly those chains of points.

Coordinates: a submap's points and keyframe poses stay in the frame they were mapped in (``submap_<id>``);
its loop-closure correction T_s maps that frame into ``map``. Applying a correction replaces T_s, so
applying the same one twice changes nothing.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from loopy_msgs_py.rotation import rotation_angle_deg
from loopy_msgs_py.slam_config import SlamConfig

from .decoders import Decoders
from .frame import PreparedFrame
from .mapping import Mapper
from .neural_point_cloud import NeuralPointCloud


def needs_new_submap(T_wc: np.ndarray, T_keyframe: np.ndarray, translation_m: float, rotation_deg: float) -> bool:
    """The global-keyframe rule: motion relative to the active submap's keyframe beyond theta or sigma."""
    rel = np.linalg.inv(T_keyframe) @ T_wc
    return bool(np.linalg.norm(rel[:3, 3]) > translation_m or rotation_angle_deg(rel) > rotation_deg)


@dataclass
class Submap:
    id: int
    mapper: Mapper
    keyframe_T_wc: np.ndarray             # global keyframe pose, in this submap's own frame
    keyframe_index: int
    keyframe_stamp: float
    # (index in this submap, index in the previous submap) of the points seeded by projection
    inherited: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    correction: np.ndarray = field(default_factory=lambda: np.eye(4))     # T_map<-submap
    frames: list = field(default_factory=list)                             # (stamp, T_wc) tracked inside
    windows: list = field(default_factory=list)                            # keyframe-window size per mapping
    local_keyframes: int = 0                                               # how many it had, once completed

    @property
    def cloud(self) -> NeuralPointCloud:
        return self.mapper.cloud

    def complete(self) -> None:
        """No more mapping here: its local keyframes go (about 3 MB each as prepared frames, 69 of them on the
        bundled bag: 230 MB of the mapper's memory); their count stays."""
        self.local_keyframes = len(self.mapper.keyframes)
        self.mapper.keyframes = []

    def local_keyframe_count(self) -> int:
        return len(self.mapper.keyframes) or self.local_keyframes

    def points_in_map(self) -> np.ndarray:
        return self.cloud.positions @ self.correction[:3, :3].T.astype(np.float32) + \
            self.correction[:3, 3].astype(np.float32)


def visible_points(cloud: NeuralPointCloud, frame: PreparedFrame, T_wc: np.ndarray, tolerance: float) -> np.ndarray:
    """Indices of points that project into the frame and lie within ``tolerance`` of its observed depth."""
    if len(cloud) == 0:
        return np.zeros(0, np.int64)
    intr = frame.intrinsics
    T_cw = np.linalg.inv(T_wc)
    pc = cloud.positions @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = pc[:, 2]
    u, v, ok = intr.pixels(pc)
    depth = frame.depth.cpu().numpy().reshape(intr.height, intr.width)
    d = np.zeros(len(z), np.float32)
    d[ok] = depth[v[ok], u[ok]]
    ok &= (d > 0) & (np.abs(z - d) < tolerance)
    return np.flatnonzero(ok)


class SubmapSet:
    """All submaps of a run; mapping always acts on the last (active) one. The decoders are shared."""

    def __init__(self, cfg: SlamConfig, decoders: Decoders, projection_tolerance: float = 0.05):
        self.cfg, self.decoders = cfg, decoders
        self.tolerance = projection_tolerance
        self.submaps: list[Submap] = []

    @property
    def active(self) -> Submap | None:
        return self.submaps[-1] if self.submaps else None

    def start(self, frame: PreparedFrame, T_wc: np.ndarray, index: int, stamp: float) -> Submap:
        """Begin a submap at a global keyframe; its local keyframes start empty (the old ones are dropped)."""
        cloud = NeuralPointCloud(self.cfg.points.feature_dim, self.cfg.device, self.cfg.points.feature_init_std,
                                 self.cfg.seed + len(self.submaps))
        inherited = np.zeros((0, 2), np.int64)
        prev = self.active
        if prev is not None:
            prev.complete()
            seen = visible_points(prev.cloud, frame, T_wc, self.tolerance)
            if len(seen):
                new = cloud.add(prev.cloud.positions[seen], prev.cloud.r_query[seen], prev.cloud.f_geo[seen].clone(),
                                prev.cloud.f_col[seen].clone())
                inherited = np.stack([new, seen], 1)
        sub = Submap(len(self.submaps), Mapper(self.cfg, self.decoders, cloud), T_wc.copy(), index, stamp, inherited)
        if prev is not None:
            sub.correction = prev.correction.copy()     # a new submap lives where its predecessor was put
        self.submaps.append(sub)
        return sub

    def apply_corrections(self, corrections: dict[int, np.ndarray]) -> int:
        """Set T_s of the given submaps (absolute, so idempotent); returns how many changed."""
        changed = 0
        for sid, T in corrections.items():
            if 0 <= sid < len(self.submaps) and not np.allclose(self.submaps[sid].correction, T, atol=1e-9):
                self.submaps[sid].correction = np.asarray(T, float).copy()
                changed += 1
        return changed
