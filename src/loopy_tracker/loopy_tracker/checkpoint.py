"""The tracker's checkpoint: what a tracker killed mid-run needs to go on where it stopped, with the same frame
count, submap ids and mapping schedule (which the mapper and loop closer follow), its trajectory so far, and
a motion prior rebuilt from the newest frames at their tracked poses.

In ``root``: ``frames.jsonl``, one line per tracked frame, appended as it is tracked (a line torn by the kill
is ignored), ``recent_NNNNN.npz``, the images of the newest ``keep`` frames (loopy_msgs_py.frame_archive), and
``keyframe_NNNNN.npz``, the relocalization keyframes (so that a restarted tracker still knows every place it
has seen), as typed arrays written whole or not at all (output_files.write_bytes).
"""
from __future__ import annotations

import io
import json
import shutil
import zipfile
from dataclasses import fields
from pathlib import Path

import numpy as np

from loopy_msgs_py.camera_model import Intrinsics
from loopy_msgs_py.frame_archive import load_frame, save_frame
from loopy_msgs_py.mapping_schedule import FrameSchedule
from loopy_msgs_py.output_files import write_bytes

from .relocalization import Keyframe
from .session import TrackedFrame

FRAMES_FILE = 'frames.jsonl'
KEYFRAME_FIELDS = tuple(f.name for f in fields(Keyframe))


class TrackerCheckpoint:
    def __init__(self, root: Path, keep: int):
        self.root, self.keep = root, max(int(keep), 1)
        self.saved_keyframes = {int(p.stem.split('_')[1]) for p in self._keyframe_files()}   # indices on disk

    def clear(self) -> None:
        """Forget everything (a reset: a restart must not bring the old path back)."""
        shutil.rmtree(self.root, ignore_errors=True)
        self.saved_keyframes = set()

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

    def _keyframe_path(self, index: int) -> Path:
        return self.root / f'keyframe_{index:05d}.npz'

    def _keyframe_files(self) -> list[Path]:
        return sorted(self.root.glob('keyframe_*.npz'))

    def sync_keyframes(self, keyframes: list[Keyframe]) -> None:
        """Write the keyframes not yet on disk, delete those the database has dropped; OSError when the disk
        refuses it."""
        held = {kf.index for kf in keyframes}
        for kf in keyframes:
            if kf.index not in self.saved_keyframes:
                self.root.mkdir(parents=True, exist_ok=True)
                buf = io.BytesIO()
                np.savez(buf, **{name: np.asarray(getattr(kf, name)) for name in KEYFRAME_FIELDS})
                write_bytes(self._keyframe_path(kf.index), buf.getvalue())
                self.saved_keyframes.add(kf.index)
        for index in self.saved_keyframes - held:
            self._keyframe_path(index).unlink(missing_ok=True)
        self.saved_keyframes &= held

    def load_keyframes(self) -> list[Keyframe]:
        """The saved keyframes in index order; a file the kill left unreadable is skipped."""
        out = []
        for path in self._keyframe_files():
            try:
                with np.load(path, allow_pickle=False) as z:
                    a = {name: z[name] for name in KEYFRAME_FIELDS}
            except (OSError, ValueError, KeyError, zipfile.BadZipFile):
                continue
            out.append(Keyframe(int(a['index']), int(a['chain']), a['descriptors'], a['points'], a['grey'],
                                a['depth_mm']))
        return out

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
