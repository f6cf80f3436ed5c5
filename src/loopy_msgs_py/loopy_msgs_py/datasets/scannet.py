"""ScanNet export layout: color/N.jpg, depth/N.png (mm, factor 1000), pose/N.txt, intrinsic/."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..camera_model import Intrinsics
from .frame import RGBDDataset


def _index(p: Path) -> int:
    return int(p.stem)


class ScanNetDataset(RGBDDataset):
    depth_factor = 1000.0

    def __init__(self, root: str | Path, fps: float = 30.0, intrinsics: Intrinsics | None = None):
        super().__init__()
        self.root = Path(root)
        self.rgb_paths = sorted((self.root / 'color').glob('*.jpg'), key=_index) or \
            sorted((self.root / 'color').glob('*.png'), key=_index)
        self.depth_paths = sorted((self.root / 'depth').glob('*.png'), key=_index)
        if not self.rgb_paths or [_index(p) for p in self.rgb_paths] != [_index(p) for p in self.depth_paths]:
            raise ValueError(f'{self.root}: colour and depth frames do not pair up')
        self.stamps = [_index(p) / fps for p in self.rgb_paths]
        self.gt_poses = []
        for p in self.rgb_paths:
            pose_file = self.root / 'pose' / f'{p.stem}.txt'
            pose = np.loadtxt(pose_file).reshape(4, 4) if pose_file.exists() else None
            # ScanNet marks untracked frames with -inf poses.
            self.gt_poses.append(pose if pose is not None and np.isfinite(pose).all() else None)
        self.intrinsics = intrinsics or self._read_intrinsics()

    def _read_intrinsics(self) -> Intrinsics:
        from .frame import read_depth
        h, w = read_depth(self.depth_paths[0], self.depth_factor).shape
        K = np.loadtxt(self.root / 'intrinsic' / 'intrinsic_depth.txt').reshape(4, 4)
        return Intrinsics(w, h, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]))
