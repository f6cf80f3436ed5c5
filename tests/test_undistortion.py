"""Undistortion at the input: a point seen through the fr1 lens lands where a pinhole camera would see it."""
import cv2
import numpy as np

from loopy_msgs_py.camera_model import Intrinsics
from loopy_msgs_py.undistortion import Undistortion

FR1 = Intrinsics(320, 240, 258.65, 258.25, 159.05, 127.4, (0.2624, -0.9531, -0.0054, 0.0026, 1.1633))


def blob_centre(depth: np.ndarray) -> np.ndarray:
    v, u = np.nonzero(depth > 0)
    return np.array([u.mean(), v.mean()])


def test_a_point_near_the_corner_moves_to_its_pinhole_projection():
    X = np.array([[0.9, -0.6, 2.0]])                             # seen about 116 px right of and 78 px above the centre
    pinhole = (FR1.K @ (X[0] / X[0, 2]))[:2]
    seen, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), FR1.K, np.array(FR1.distortion))
    seen = seen.reshape(2)
    assert np.linalg.norm(seen - pinhole) > 3                    # the lens moves it by pixels
    u, v = np.meshgrid(np.arange(FR1.width), np.arange(FR1.height))
    disk = ((u - seen[0]) ** 2 + (v - seen[1]) ** 2 <= 2.5 ** 2)
    depth = np.where(disk, 2.0, 0.0).astype(np.float32)
    rgb = np.dstack([disk * 255] * 3).astype(np.uint8)
    rgb_u, depth_u, intr_u = Undistortion()(rgb, depth, FR1)
    assert intr_u.distortion == () and intr_u.K.tolist() == FR1.K.tolist()
    assert np.linalg.norm(blob_centre(depth_u) - pinhole) < 0.5
    assert set(np.unique(depth_u)) <= {0.0, 2.0}                  # nearest neighbour: no depth between surfaces
    assert rgb_u.shape == rgb.shape and rgb_u[..., 0].max() > 128


def test_a_pinhole_camera_passes_through_untouched():
    cam = Intrinsics(320, 240, 258.65, 258.25, 159.05, 127.4, (0.0, 0.0, 0.0, 0.0, 0.0))
    rgb, depth = np.zeros((240, 320, 3), np.uint8), np.ones((240, 320), np.float32)
    out = Undistortion()(rgb, depth, cam)
    assert out[0] is rgb and out[1] is depth and out[2] is cam
