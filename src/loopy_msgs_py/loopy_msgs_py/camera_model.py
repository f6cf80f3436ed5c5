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

    def to_dict(self) -> dict:
        return {'width': self.width, 'height': self.height, 'fx': self.fx, 'fy': self.fy,
                'cx': self.cx, 'cy': self.cy, 'distortion': list(self.distortion),
                'distortion_model': self.distortion_model}

    @staticmethod
    def from_dict(d: dict) -> 'Intrinsics':
        return Intrinsics(int(d['width']), int(d['height']), float(d['fx']), float(d['fy']),
                          float(d['cx']), float(d['cy']), tuple(float(x) for x in d.get('distortion', ())),
                          d.get('distortion_model', 'plumb_bob'))
