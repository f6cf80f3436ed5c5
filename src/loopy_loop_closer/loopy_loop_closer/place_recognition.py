"""Bag-of-words place recognition over global keyframes (paper Sec. 3.2).

Every global keyframe's ORB descriptors become a BoW vector. A new keyframe queries the database for its
top K matches; a match counts only if its score beats s_min, the lowest score between the keyframe and the
frames of its own submap (what 'looks like the same place' means for this camera and scene), and only
between submaps at least ``min_gap`` apart (neighbours overlap anyway and are joined by odometry).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .vocabulary import Vocabulary


def orb_descriptors(rgb_u8: np.ndarray, n_features: int = 1000) -> np.ndarray:
    """(N, 32) uint8 ORB descriptors of an RGB image (empty when it has no texture)."""
    grey = cv2.cvtColor(rgb_u8, cv2.COLOR_RGB2GRAY) if rgb_u8.ndim == 3 else rgb_u8
    _, desc = cv2.ORB_create(nfeatures=n_features).detectAndCompute(grey, None)
    return desc if desc is not None else np.zeros((0, 32), np.uint8)


@dataclass
class PlaceEntry:
    submap_id: int
    bow: dict[int, float]
    s_min: float = 1.0          # lowest score between the keyframe and its submap's frames so far


@dataclass
class LoopCandidate:
    query: int                  # submap id of the new keyframe
    match: int                  # submap id of the recognised place
    score: float
    s_min: float


@dataclass
class PlaceRecognizer:
    vocabulary: Vocabulary
    top_k: int = 4
    min_gap: int = 2
    n_features: int = 1000
    entries: dict[int, PlaceEntry] = field(default_factory=dict)

    def bow(self, rgb_u8: np.ndarray) -> dict[int, float]:
        return self.vocabulary.transform(orb_descriptors(rgb_u8, self.n_features))

    def add_keyframe(self, submap_id: int, rgb_u8: np.ndarray) -> PlaceEntry:
        entry = PlaceEntry(submap_id, self.bow(rgb_u8))
        self.entries[submap_id] = entry
        return entry

    def observe_frame(self, submap_id: int, rgb_u8: np.ndarray) -> float | None:
        """A frame of the submap: lowers its s_min if the frame scores lower against the keyframe."""
        entry = self.entries.get(submap_id)
        if entry is None:
            return None
        entry.s_min = min(entry.s_min, Vocabulary.score(entry.bow, self.bow(rgb_u8)))
        return entry.s_min

    def query(self, submap_id: int) -> list[LoopCandidate]:
        """Top-K earlier keyframes at least ``min_gap`` submaps away whose score beats this keyframe's s_min."""
        entry = self.entries[submap_id]
        scored = sorted(((Vocabulary.score(entry.bow, other.bow), sid) for sid, other in self.entries.items()
                         if submap_id - sid >= self.min_gap), reverse=True)[:self.top_k]
        return [LoopCandidate(submap_id, sid, s, entry.s_min) for s, sid in scored if s > entry.s_min]
