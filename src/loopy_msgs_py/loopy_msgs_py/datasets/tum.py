"""TUM-RGBD layout: rgb.txt, depth.txt, groundtruth.txt (stamp tx ty tz qx qy qz qw), depth factor 5000."""
from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from ..camera_model import Intrinsics
from ..time_sync import match_sorted
from .frame import RGBDDataset

log = logging.getLogger(__name__)

# The benchmark's published calibrations (ROS default "fr1/2/3" intrinsics).
TUM_INTRINSICS = {
    'freiburg1': Intrinsics(640, 480, 517.3, 516.5, 318.6, 255.3, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    'freiburg2': Intrinsics(640, 480, 520.9, 521.0, 325.1, 249.7, (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    'freiburg3': Intrinsics(640, 480, 535.4, 539.2, 320.1, 247.6),
}


def read_list(path: Path) -> list[tuple[float, list[str]]]:
    rows = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line.startswith('#'):
            continue
        parts = line.replace(',', ' ').split()
        rows.append((float(parts[0]), parts[1:]))
    return rows


def tum_pose_to_matrix(values) -> np.ndarray:
    tx, ty, tz, qx, qy, qz, qw = (float(v) for v in values[:7])
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([qx, qy, qz, qw]).as_matrix()
    T[:3, 3] = [tx, ty, tz]
    return T


def load_intrinsics_yaml(path: Path) -> Intrinsics:
    return Intrinsics.from_dict(yaml.safe_load(path.read_text()))


class TUMDataset(RGBDDataset):
    depth_factor = 5000.0

    def __init__(self, root: str | Path, max_dt: float = 0.08, intrinsics: Intrinsics | None = None):
        super().__init__()
        self.root = Path(root)
        self.intrinsics = intrinsics or self._find_intrinsics()
        rgb = read_list(self.root / 'rgb.txt')
        depth = read_list(self.root / 'depth.txt')
        gt_file = self.root / 'groundtruth.txt'
        gt = read_list(gt_file) if gt_file.exists() else []
        pairs = match_sorted([s for s, _ in rgb], [s for s, _ in depth], max_dt)
        gt_stamps = np.array([s for s, _ in gt])
        for i, j in pairs:
            stamp = rgb[i][0]
            pose = None
            if len(gt_stamps):
                k = int(np.argmin(np.abs(gt_stamps - stamp)))
                if abs(gt_stamps[k] - stamp) < max_dt:
                    pose = tum_pose_to_matrix(gt[k][1])
            self.rgb_paths.append(self.root / rgb[i][1][0])
            self.depth_paths.append(self.root / depth[j][1][0])
            self.stamps.append(stamp)
            self.gt_poses.append(pose)
        if not self.rgb_paths:
            raise ValueError(f'no colour/depth pairs within {max_dt} s in {self.root}')

    def _find_intrinsics(self) -> Intrinsics:
        for name in ('intrinsics.yaml', 'camera.yaml'):
            if (self.root / name).exists():
                return load_intrinsics_yaml(self.root / name)
        for key, intr in TUM_INTRINSICS.items():
            if key in self.root.name:
                return intr
        raise ValueError(f'{self.root}: no intrinsics.yaml and no freiburg1/2/3 in the folder name; '
                         'pass intrinsics explicitly')
