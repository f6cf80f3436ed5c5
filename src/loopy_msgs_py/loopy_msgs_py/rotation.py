"""The one rotation-angle formula (submap trigger, loop-edge checks, RPE)."""
from __future__ import annotations

import numpy as np


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix, in degrees (from its trace, clipped against round-off)."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R[:3, :3]) - 1) / 2, -1.0, 1.0))))
