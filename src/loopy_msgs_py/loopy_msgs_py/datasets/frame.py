"""The unit every reader yields, and the reader interface."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..camera_model import Intrinsics


@dataclass
class Frame:
    index: int
    stamp: float
    rgb: np.ndarray            # HxWx3 uint8, RGB order
    depth: np.ndarray          # HxW float32 metres, 0 = invalid
    intrinsics: Intrinsics
    gt_pose: np.ndarray | None  # 4x4 camera-to-world (optical frame), evaluation only


class RGBDDataset:
    """A sequence of frames read lazily from disk."""
    depth_factor: float = 1.0
    intrinsics: Intrinsics

    def __init__(self) -> None:
        self.rgb_paths: list[Path] = []
        self.depth_paths: list[Path] = []
        self.stamps: list[float] = []
        self.gt_poses: list[np.ndarray | None] = []

    def __len__(self) -> int:
        return len(self.rgb_paths)

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    def __getitem__(self, i: int) -> Frame:
        if not 0 <= i < len(self):
            raise IndexError(i)
        rgb = read_rgb(self.rgb_paths[i])
        depth = read_depth(self.depth_paths[i], self.depth_factor)
        if rgb.shape[:2] != depth.shape:
            rgb = cv2.resize(rgb, (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_AREA)
        return Frame(i, self.stamps[i], rgb, depth, self.intrinsics, self.gt_poses[i])

    @property
    def has_ground_truth(self) -> bool:
        return any(p is not None for p in self.gt_poses)


def read_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise OSError(f'cannot read colour image {path}')
    return np.ascontiguousarray(bgr[..., ::-1])


def read_depth(path: Path, factor: float) -> np.ndarray:
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.ndim != 2:
        raise OSError(f'cannot read single-channel depth image {path}')
    d = raw.astype(np.float32) / np.float32(factor)
    d[~np.isfinite(d)] = 0.0
    return d
