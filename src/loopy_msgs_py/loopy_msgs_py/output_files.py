"""Output files that fail loudly, and a node's report of the writes that failed.

A full disk or a read-only directory raises OSError here, and a file is replaced only once its new content is
whole (written beside it, then renamed). Open3D's PLY writer and OpenCV's imwrite report success while they
leave a truncated file on a full disk (measured on a 64 kB tmpfs), so images are encoded in memory and written
by Python, and a cloud or mesh is read back and counted before it replaces the old file.
"""
from __future__ import annotations

import errno
import os
import shutil
import sys
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d


def write_bytes(path: str | Path, data: bytes) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + '.tmp')
    try:
        with open(tmp, 'wb') as f:
            f.write(data)
        tmp.replace(path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path: str | Path, text: str) -> None:
    write_bytes(path, text.encode())


def write_image(path: str | Path, image: np.ndarray) -> None:
    """``image`` as cv2.imwrite takes it (BGR or single-channel), encoded by the file's extension."""
    ok, buf = cv2.imencode(Path(path).suffix, image)
    if not ok:
        raise OSError(f'{path}: OpenCV cannot encode a {image.shape} {image.dtype} image')
    write_bytes(path, buf.tobytes())


def _write_ply(path: Path, write, read, count, n: int) -> None:
    tmp = path.with_name(path.stem + '.tmp' + path.suffix)      # Open3D picks the format by the extension
    try:
        open(tmp, 'wb').close()         # a read-only or missing directory fails here, with its own errno
        write(str(tmp))
        got = count(read(str(tmp)))
        if got != n:
            full = shutil.disk_usage(tmp.parent).free == 0
            raise OSError(errno.ENOSPC if full else errno.EIO, os.strerror(errno.ENOSPC if full else errno.EIO),
                          f'{path} ({got} of {n} vertices read back)')
        tmp.replace(path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def write_point_cloud(path: str | Path, cloud: o3d.geometry.PointCloud) -> None:
    _write_ply(Path(path), lambda p: o3d.io.write_point_cloud(p, cloud), o3d.io.read_point_cloud,
               lambda c: len(c.points), len(cloud.points))


def write_triangle_mesh(path: str | Path, mesh: o3d.geometry.TriangleMesh) -> None:
    _write_ply(Path(path), lambda p: o3d.io.write_triangle_mesh(p, mesh), o3d.io.read_triangle_mesh,
               lambda m: len(m.vertices), len(mesh.vertices))


class WriteFailures:
    """Failed output writes, reported once per kind: the first as one clear error naming the file and the
    cause, later ones only counted, so that a node on a full disk keeps running and its log stays readable."""

    def __init__(self, log=lambda text: print(text, file=sys.stderr)):
        self.log = log
        self.count: Counter = Counter()

    def report(self, what: str, exc: OSError) -> None:
        self.count[what] += 1
        if self.count[what] == 1:
            self.log(f'could not write {what}: {exc}. It is not saved; the node keeps running (later failures to '
                     f'write {what} are counted, not logged)')

    def attempt(self, what: str, write, *args, **kwargs) -> bool:
        """``write(*args, **kwargs)``; False (and reported) when it raised OSError."""
        try:
            write(*args, **kwargs)
            return True
        except OSError as exc:
            self.report(what, exc)
            return False
