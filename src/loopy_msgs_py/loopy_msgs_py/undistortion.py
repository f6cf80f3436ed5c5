"""Lens undistortion, applied once where frames enter (the nodes' RGB-D input and loopy-offline's reader), so
that tracking, mapping and loop closure all see pinhole images.

OpenCV's maps for the plumb-bob model, computed once per camera; the undistorted images keep the same K.
Colour is interpolated bilinearly, depth by nearest neighbour (an average across a depth edge is a surface
that does not exist); pixels that map outside the image get depth 0 (invalid). On the fr1/rpy copy the
frame-to-model motion prior alone goes from 3.32 to 2.95 cm with it (docs/deviations.md 16).
"""
from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from .camera_model import Intrinsics


class Undistortion:
    def __init__(self):
        self._camera: Intrinsics | None = None
        self._maps = None

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray, Intrinsics]:
        """(rgb, depth, intrinsics) without distortion; unchanged when the camera has none."""
        if not any(intr.distortion):
            return rgb, depth, intr
        if intr != self._camera:
            self._maps = cv2.initUndistortRectifyMap(intr.K, np.asarray(intr.distortion, np.float64), None, intr.K,
                                                     (intr.width, intr.height), cv2.CV_32FC1)
            self._camera = intr
        mx, my = self._maps
        rgb = cv2.remap(rgb, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        depth = cv2.remap(depth, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return rgb, depth, replace(intr, distortion=())
