"""One RGB-D frame as an .npz file: what a node's checkpoint keeps so that a restarted node has its images.

Plain typed arrays only (loaded with ``allow_pickle=False``); written whole or not at all (output_files).
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from .camera_model import Intrinsics
from .output_files import write_bytes


def save_frame(path: Path, rgb: np.ndarray, depth: np.ndarray, intr: Intrinsics, **arrays) -> None:
    buf = io.BytesIO()
    np.savez(buf, rgb=rgb, depth=depth.astype(np.float32),
             intrinsics=np.array([intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy], np.float64),
             distortion=np.array(intr.distortion, np.float64), distortion_model=np.array(intr.distortion_model),
             **{k: np.asarray(v) for k, v in arrays.items()})
    write_bytes(path, buf.getvalue())


def load_frame(path: Path) -> tuple[np.ndarray, np.ndarray, Intrinsics, dict[str, np.ndarray]]:
    """(rgb, depth, intrinsics, the other arrays saved with them)."""
    with np.load(path, allow_pickle=False) as z:
        w, h, fx, fy, cx, cy = z['intrinsics']
        intr = Intrinsics(int(w), int(h), float(fx), float(fy), float(cx), float(cy),
                          tuple(float(d) for d in z['distortion']), str(z['distortion_model']))
        rest = {k: z[k] for k in z.files if k not in ('rgb', 'depth', 'intrinsics', 'distortion', 'distortion_model')}
        return z['rgb'], z['depth'], intr, rest
