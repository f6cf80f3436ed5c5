"""The tracker's checkpoint: what a tracker killed mid-run needs to go on where it stopped, with the same frame
count, submap ids and mapping schedule (which the mapper and loop closer follow), its trajectory so far, and
a motion prior rebuilt from the newest frames at their tracked poses.

In ``root``: ``frames.jsonl``, one line per tracked frame, appended as it is tracked (a line torn by the kill
is ignored), and ``recent_NNNNN.npz``, the images of the newest ``keep`` frames (loopy_msgs_py.frame_archive).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from loopy_msgs_py.camera_model import Intrinsics
from loopy_msgs_py.frame_archive import load_frame, save_frame
from loopy_msgs_py.mapping_schedule import FrameSchedule

from .session import TrackedFrame

FRAMES_FILE = 'frames.jsonl'


class TrackerCheckpoint:
    def __init__(self, root: Path, keep: int):
        self.root, self.keep = root, max(int(keep), 1)

    def exists(self) -> bool:
        return (self.root / FRAMES_FILE).exists()

    def append(self, f: TrackedFrame, rgb: np.ndarray, depth: np.ndarray, intr: Intrinsics) -> None:
        """After frame ``f`` is tracked; OSError when the disk refuses it."""
        self.root.mkdir(parents=True, exist_ok=True)
        s = f.schedule
        record = {'index': f.index, 'stamp_ns': f.stamp_ns, 'submap_id': f.submap_id,
                  'T_local': np.asarray(f.T_local).reshape(-1).tolist(), 'new_submap': s.new_submap,
                  'mapping': s.mapping, 'keyframe': s.keyframe, 'tracked': f.tracked, 'loss': f.loss,
                  'valid_rays': f.valid_rays, 'iterations': f.iterations, 'fallback': f.fallback,
                  'track_s': f.track_s, 'chain_start': f.chain_start}
        save_frame(self.root / f'recent_{f.index:05d}.npz', rgb, depth, intr)
        (self.root / f'recent_{f.index - self.keep:05d}.npz').unlink(missing_ok=True)
        with open(self.root / FRAMES_FILE, 'a') as fh:
            fh.write(json.dumps(record) + '\n')

    def load(self) -> tuple[list[TrackedFrame], list[tuple]]:
        """(the tracked frames in order, the newest frames' (rgb, depth, intrinsics, T_local) that still have
        their images)."""
        frames: list[TrackedFrame] = []
        for line in (self.root / FRAMES_FILE).read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                break                                   # the line the kill tore, and nothing after it
            if r['index'] != len(frames):
                break
            T = np.array(r['T_local'], np.float64).reshape(4, 4)
            frames.append(TrackedFrame(r['index'], r['stamp_ns'], T, T, r['submap_id'],
                                       FrameSchedule(r['index'], r['new_submap'], r['mapping'], r['keyframe']),
                                       r['tracked'], r['loss'], r['valid_rays'], r['iterations'], r['fallback'],
                                       r['track_s'], chain_start=r.get('chain_start', False)))
        recent = []
        for f in frames[-self.keep:]:
            path = self.root / f'recent_{f.index:05d}.npz'
            if path.exists():
                rgb, depth, intr, _ = load_frame(path)
                recent.append((rgb, depth, intr, f.T_local))
        return frames, recent
