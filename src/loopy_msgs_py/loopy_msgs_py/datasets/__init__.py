"""Readers for RGB-D datasets: TUM-RGBD, Replica (NICE-SLAM layout) and ScanNet.

Each reader yields ``Frame`` objects: stamp in seconds, RGB uint8, depth in metres (0 = invalid), the
intrinsics and, where the dataset has it, the ground-truth camera-to-world pose (for evaluation only).
"""
from .frame import Frame, RGBDDataset  # noqa: F401
from .open import open_dataset  # noqa: F401
