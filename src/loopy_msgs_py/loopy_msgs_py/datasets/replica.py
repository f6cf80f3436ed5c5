"""Replica in the NICE-SLAM layout: results/frame*.jpg, results/depth*.png, traj.txt (16 values per line)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..camera_model import Intrinsics
from .frame import RGBDDataset

# NICE-SLAM's Replica camera (configs/Replica/replica.yaml).
REPLICA_INTRINSICS = Intrinsics(1200, 680, 600.0, 600.0, 599.5, 339.5)


class ReplicaDataset(RGBDDataset):
    depth_factor = 6553.5

    def __init__(self, root: str | Path, fps: float = 30.0, intrinsics: Intrinsics | None = None):
        super().__init__()
        self.root = Path(root)
        self.intrinsics = intrinsics or self._find_intrinsics()
        results = self.root / 'results'
        self.rgb_paths = sorted(results.glob('frame*.jpg')) or sorted(results.glob('frame*.png'))
        self.depth_paths = sorted(results.glob('depth*.png'))
        if not self.rgb_paths or len(self.rgb_paths) != len(self.depth_paths):
            raise ValueError(f'{results}: {len(self.rgb_paths)} colour and {len(self.depth_paths)} depth images')
        self.stamps = [i / fps for i in range(len(self.rgb_paths))]
        traj = self.root / 'traj.txt'
        if traj.exists():
            poses = np.loadtxt(traj).reshape(-1, 4, 4)
            if len(poses) < len(self.rgb_paths):
                raise ValueError(f'{traj}: {len(poses)} poses for {len(self.rgb_paths)} frames')
            self.gt_poses = list(poses[:len(self.rgb_paths)])
        else:
            self.gt_poses = [None] * len(self.rgb_paths)

    def _find_intrinsics(self) -> Intrinsics:
        from .tum import load_intrinsics_yaml
        path = self.root / 'intrinsics.yaml'
        return load_intrinsics_yaml(path) if path.exists() else REPLICA_INTRINSICS
