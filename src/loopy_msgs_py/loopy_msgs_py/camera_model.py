"""Pinhole camera intrinsics (ROS-free)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels, with optional plumb-bob distortion coefficients."""
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = field(default=())
    distortion_model: str = 'plumb_bob'

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def pixel_rays(self, dtype=np.float64) -> np.ndarray:
        """Camera-frame ray directions with z = 1 for every pixel centre (OpenCV convention), HxWx3."""
        u, v = np.meshgrid(np.arange(self.width, dtype=dtype), np.arange(self.height, dtype=dtype))
        return np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], axis=-1)

    def pixels(self, pc: np.ndarray, z_min: float = 1e-3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest pixel (u, v) of camera-frame points pc (N, 3), and whether it lies in the image with the
        point in front of the camera (z > z_min)."""
        z = pc[:, 2]
        front = z > z_min
        zs = np.where(front, z, 1.0)
        u = np.round(self.fx * pc[:, 0] / zs + self.cx).astype(np.int64)
        v = np.round(self.fy * pc[:, 1] / zs + self.cy).astype(np.int64)
        return u, v, front & (u >= 0) & (u < self.width) & (v >= 0) & (v < self.height)

    def to_dict(self) -> dict:
        return {'width': self.width, 'height': self.height, 'fx': self.fx, 'fy': self.fy,
                'cx': self.cx, 'cy': self.cy, 'distortion': list(self.distortion),
                'distortion_model': self.distortion_model}

    @staticmethod
    def from_dict(d: dict) -> 'Intrinsics':
        return Intrinsics(int(d['width']), int(d['height']), float(d['fx']), float(d['fy']),
                          float(d['cx']), float(d['cy']), tuple(float(x) for x in d.get('distortion', ())),
                          d.get('distortion_model', 'plumb_bob'))
