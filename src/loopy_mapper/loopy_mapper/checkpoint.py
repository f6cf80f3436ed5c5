"""The mapper's checkpoint: what a mapper killed mid-run (``kill -9``, out of memory) needs to resume.

Written as mapping goes, each file whole or not at all (output_files), into ``root``:

- ``submap_NNN.safetensors``: a submap's points, features, keyframe pose, correction and frames, after each
  mapping step of the active submap, and once more when the next submap starts;
- ``decoders.safetensors`` after each mapping step (the colour decoder and encodings are optimised);
- ``stored_NNNNN.npz``: each frame kept for the end of capture; ``keyframe_NNNNN.npz``: the active submap's
  local keyframes (the mapping window), each written once;
- ``session.json`` last: the counters and what the files above are, so a kill between two writes leaves the
  previous step's checkpoint readable.

Only typed arrays and JSON, never pickles. A restarted mapper loses what came after its last mapping step
(a few frames); the frames the tracker sends next go on in the restored active submap or start the next.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from safetensors.numpy import load_file, save as safetensors_bytes

from loopy_msgs_py.frame_archive import load_frame, save_frame
from loopy_msgs_py.output_files import write_bytes, write_text

from .finalize import StoredFrame
from .frame import prepare_frame
from .mapping import Keyframe, Mapper
from .neural_point_cloud import NeuralPointCloud
from .submap import Submap

SESSION_FILE = 'session.json'


def submap_arrays(s: Submap) -> dict[str, np.ndarray]:
    """A submap as plain arrays (its model file, in the saved map and in the checkpoint)."""
    state = s.cloud.state()
    state.update(keyframe_T_wc=s.keyframe_T_wc.astype(np.float64), correction=s.correction.astype(np.float64),
                 inherited=s.inherited.astype(np.int64),
                 frame_stamps_ns=np.array([f[0] for f in s.frames], np.int64),
                 frame_poses=np.array([f[1] for f in s.frames], np.float64).reshape(-1, 4, 4))
    return {k: np.ascontiguousarray(v) for k, v in state.items()}


class MapperCheckpoint:
    def __init__(self, root: Path):
        self.root = root
        self._frames_written: set[str] = set()
        self._active_written: int | None = None

    def exists(self) -> bool:
        return (self.root / SESSION_FILE).exists()

    def write(self, session, stamp_ns: int) -> None:
        """After ``session`` (a MappingSession) mapped the frame of ``stamp_ns``; OSError when the disk refuses it."""
        self.root.mkdir(parents=True, exist_ok=True)
        subs = session.submaps.submaps
        active = session.submaps.active
        if self._active_written is not None and self._active_written != active.id:
            done = subs[self._active_written]     # complete: its frames since its last mapping step too
            write_bytes(self.root / f'submap_{done.id:03d}.safetensors', safetensors_bytes(submap_arrays(done)))
            for old in self.root.glob('keyframe_*.npz'):    # its local keyframes are no longer needed
                old.unlink(missing_ok=True)
                self._frames_written.discard(old.name)
        for f in session.stored:
            self._frame(f'stored_{f.index:05d}.npz', f.rgb, f.depth, f.intrinsics, submap_id=f.submap_id,
                        T_local=f.T_local, held_back=f.held_back)
        for kf in active.mapper.keyframes:
            intr = kf.frame.intrinsics
            depth = kf.frame.depth.cpu().numpy().reshape(intr.height, intr.width)
            self._frame(f'keyframe_{kf.index:05d}.npz', kf.frame.rgb_u8, depth, intr, T_wc=kf.T_wc)
        write_bytes(self.root / f'submap_{active.id:03d}.safetensors', safetensors_bytes(submap_arrays(active)))
        session.decoders.save(self.root / 'decoders.safetensors')
        self._active_written = active.id
        write_text(self.root / SESSION_FILE, json.dumps({
            'stamp_ns': stamp_ns, 'frames': session.frames, 'mapped': session.mapped, 'held_window': session._held_window,
            'keyframe_indices': sorted(session.keyframe_indices),
            'stored': [f.index for f in session.stored],
            'submaps': [{'id': s.id, 'keyframe_index': s.keyframe_index, 'keyframe_stamp': s.keyframe_stamp,
                         'windows': s.windows} for s in subs],
            'local_keyframes': [kf.index for kf in active.mapper.keyframes]}) + '\n')

    def _frame(self, name: str, rgb, depth, intr, **arrays) -> None:
        if name not in self._frames_written:
            save_frame(self.root / name, rgb, depth, intr, **arrays)
            self._frames_written.add(name)

    def restore(self, session) -> tuple[int, int]:
        """Load the checkpoint into a fresh ``session``; returns the submaps restored and the stamp of the last
        frame mapped."""
        meta = json.loads((self.root / SESSION_FILE).read_text())
        cfg = session.cfg
        session.decoders.load(self.root / 'decoders.safetensors')
        for m in meta['submaps']:
            z = load_file(str(self.root / f'submap_{m["id"]:03d}.safetensors'))
            cloud = NeuralPointCloud.from_state(z, cfg.device)
            frames = [(int(t), T) for t, T in zip(z['frame_stamps_ns'], z['frame_poses'])]
            session.submaps.submaps.append(Submap(m['id'], Mapper(cfg, session.decoders, cloud), z['keyframe_T_wc'],
                                                  m['keyframe_index'], m['keyframe_stamp'], z['inherited'],
                                                  z['correction'], frames, list(m['windows'])))
        active = session.submaps.active
        for index in meta['local_keyframes']:
            rgb, depth, intr, extra = load_frame(self.root / f'keyframe_{index:05d}.npz')
            active.mapper.keyframes.append(Keyframe(prepare_frame(rgb, depth, intr, cfg.points, cfg.device),
                                                    extra['T_wc'], index))
        for index in meta['stored']:
            rgb, depth, intr, extra = load_frame(self.root / f'stored_{index:05d}.npz')
            session.stored.append(StoredFrame(index, rgb, depth, intr, int(extra['submap_id']), extra['T_local'],
                                              bool(extra['held_back'])))
        session.frames, session.mapped = meta['frames'], meta['mapped']
        session._held_window = meta['held_window']
        session.keyframe_indices = set(meta['keyframe_indices'])
        self._frames_written = {p.name for p in self.root.glob('*.npz')}
        self._active_written = active.id
        return len(session.submaps.submaps), int(meta['stamp_ns'])
