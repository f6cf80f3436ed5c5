"""Loop-closure corrections T_map<-submap as every node applies them (on the wire: one PoseArray whose i-th
pose is submap i's correction, see conversions.pose).

A submap the loop closer has not seen yet started in its newest predecessor's frame, so it carries that
predecessor's correction."""
from __future__ import annotations

import numpy as np


def correction_of(corrections: dict[int, np.ndarray], submap_id: int) -> np.ndarray:
    known = [s for s in corrections if s <= submap_id]
    return corrections[max(known)] if known else np.eye(4)


def dense_corrections(corrections: dict[int, np.ndarray], upto: int) -> dict[int, np.ndarray]:
    """A correction for every submap id 0..upto."""
    return {sid: correction_of(corrections, sid) for sid in range(upto + 1)}
