"""The mapping schedule (paper Sec. 3.1, keyframes): which tracked frames are mapped and which are local
keyframes. ROS-free; the tracker alone runs it, and its decision travels with each tracked frame."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class FrameSchedule:
    """The schedule's decision for one tracked frame. The tracker makes it and it travels with the frame
    (loopy_msgs_py.conversions.tracked_frame), so the mapper follows it and never decides on its own."""
    index: int                  # the tracker's frame count
    new_submap: bool            # a global keyframe: it starts a submap
    mapping: bool               # the mapper maps it
    keyframe: bool              # a local keyframe: it joins its submap's keyframe window


class MappingSchedule:
    """Which frames are mapped and which of them are local keyframes: every ``every``-th frame, counted from
    the last mapped one, and every global keyframe is mapped; a mapped frame is a local keyframe when it lies
    a multiple of ``keyframe_every`` frames after its submap's global keyframe (so every submap gets its
    local keyframes, whatever index it starts at). Only the tracker runs it."""

    def __init__(self, every: int, keyframe_every: int = 0):
        self.every, self._since = max(int(every), 1), 0
        self.keyframe_every = max(int(keyframe_every), 1) if keyframe_every else self.every
        self._in_submap = 0

    def step(self, index: int, new_submap: bool) -> FrameSchedule:
        mapping = new_submap or self._since + 1 >= self.every
        self._since = 0 if mapping else self._since + 1
        self._in_submap = 0 if new_submap else self._in_submap + 1
        return FrameSchedule(index, new_submap, mapping, mapping and self._in_submap % self.keyframe_every == 0)
