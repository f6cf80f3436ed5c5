"""Solid (3-D) procedural textures: view-independent albedo with gradients at many scales.

Colour is a function of the world position of a surface point, so the same point has the same colour from
every view (a photometric-consistency assumption that the tracker's re-rendering loss relies on).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class ValueNoise:
    """Smooth lattice value noise in 3-D (trilinear, smoothstep), deterministic from a seed."""

    def __init__(self, seed: int, size: int = 256):
        rng = np.random.default_rng(seed)
        self.perm = rng.permutation(size).astype(np.int64)
        self.values = rng.random(size)
        self.size = size

    def _lattice(self, i, j, k):
        p, n = self.perm, self.size
        return self.values[p[(p[(p[i % n] + j) % n] + k) % n]]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        f = np.floor(x)
        t = x - f
        t = t * t * (3 - 2 * t)
        i, j, k = (f[:, d].astype(np.int64) for d in range(3))
        out = 0.0
        for di in (0, 1):
            wx = t[:, 0] if di else 1 - t[:, 0]
            for dj in (0, 1):
                wy = t[:, 1] if dj else 1 - t[:, 1]
                for dk in (0, 1):
                    wz = t[:, 2] if dk else 1 - t[:, 2]
                    out = out + wx * wy * wz * self._lattice(i + di, j + dj, k + dk)
        return out

    def fractal(self, x: np.ndarray, octaves: int = 4) -> np.ndarray:
        total, amp, norm = 0.0, 1.0, 0.0
        for o in range(octaves):
            total = total + amp * self(x * (2.0 ** o) + 17.0 * o)
            norm += amp
            amp *= 0.5
        return total / norm


@dataclass
class SurfaceTexture:
    """Two-colour blend driven by fractal noise, optionally multiplied by tiles or stripes."""
    color_a: np.ndarray
    color_b: np.ndarray
    scale: float            # noise frequency (1/m)
    pattern: str = 'noise'  # 'noise', 'tiles' or 'stripes'
    period: float = 0.5     # tile or stripe period (m)

    def albedo(self, pts: np.ndarray, noise: ValueNoise) -> np.ndarray:
        n = noise.fractal(pts * self.scale)
        col = self.color_a[None] * (1 - n[:, None]) + self.color_b[None] * n[:, None]
        if self.pattern == 'tiles':
            u = np.mod(pts / self.period, 1.0)
            grout = ((u < 0.04) | (u > 0.96)).sum(axis=1) >= 2
            checker = (np.floor(pts / self.period).sum(axis=1).astype(np.int64) % 2 == 0)
            col = col * np.where(checker, 1.0, 0.75)[:, None]
            col[grout] = 0.25
        elif self.pattern == 'stripes':
            s = 0.5 + 0.5 * np.sin(2 * np.pi * (pts[:, 0] + pts[:, 1]) / self.period)
            col = col * (0.65 + 0.35 * s)[:, None]
        return col


@dataclass
class Decal:
    """A coloured axis-aligned 3-D box region (a poster, a book spine) painted onto whatever lies inside it."""
    lo: np.ndarray
    hi: np.ndarray
    color: np.ndarray
    checker: float = 0.0    # >0: checker cell size (m) in the decal

    def paint(self, pts: np.ndarray, col: np.ndarray) -> None:
        inside = np.all((pts >= self.lo) & (pts <= self.hi), axis=1)
        if not inside.any():
            return
        c = np.broadcast_to(self.color, (int(inside.sum()), 3)).copy()
        if self.checker > 0:
            cell = np.floor(pts[inside] / self.checker).sum(axis=1).astype(np.int64) % 2
            c[cell == 1] = 1.0 - c[cell == 1]
        col[inside] = c
