"""The generator: deterministic, a real loop, depth that agrees with its own GT mesh, realistic noise."""
import filecmp

import cv2
import numpy as np
import open3d as o3d
import pytest

from conftest import BUNDLED_BAG
from loopy_msgs_py.bags.bag_io import read_bag_frames
from loopy_msgs_py.datasets import open_dataset
from loopy_msgs_py.synthetic.generate import SequenceSpec, generate_sequence
from loopy_msgs_py.synthetic.noise import kinect_depth_noise
from loopy_msgs_py.synthetic.renderer import RoomRenderer
from loopy_msgs_py.synthetic.room import build_room
from loopy_msgs_py.synthetic.trajectory import loop_trajectory


def backproject(frame):
    intr = frame.intrinsics
    rays = intr.pixel_rays()
    valid = frame.depth > 0
    pts_cam = rays[valid] * frame.depth[valid, None]
    T = frame.gt_pose
    return pts_cam @ T[:3, :3].T + T[:3, 3]


def mesh_distance(mesh_path, pts):
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(o3d.io.read_triangle_mesh(str(mesh_path))))
    return scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()


def test_deterministic_from_seed(tmp_path):
    spec = SequenceSpec(frames=3, width=64, height=48, seed=11)
    a = generate_sequence(tmp_path / 'a', spec)
    b = generate_sequence(tmp_path / 'b', spec)
    c = generate_sequence(tmp_path / 'c', SequenceSpec(frames=3, width=64, height=48, seed=12))
    for rel in ('rgb.txt', 'groundtruth.txt', 'intrinsics.yaml'):
        assert filecmp.cmp(a / rel, b / rel, shallow=False)
    names = sorted(p.name for p in (a / 'rgb').iterdir())
    for sub in ('rgb', 'depth'):
        for n in names:
            assert filecmp.cmp(a / sub / n, b / sub / n, shallow=False)
    assert not filecmp.cmp(a / 'rgb' / names[0], c / 'rgb' / names[0], shallow=False)


def test_exact_depth_lies_on_gt_mesh(tmp_path):
    seq = generate_sequence(tmp_path / 's', SequenceSpec(frames=6, width=96, height=72, seed=2, noise=False))
    ds = open_dataset(seq)
    assert ds.has_ground_truth and ds.intrinsics.width == 96
    for i in (0, 3, 5):
        f = ds[i]
        assert (f.depth > 0).mean() > 0.99                       # a closed room: every ray hits
        d = mesh_distance(seq / 'gt_mesh.ply', backproject(f))
        # TUM depth is stored in 0.2 mm steps; 1 mm bounds the rounding along slanted rays
        assert np.percentile(d, 99.9) < 1e-3, np.percentile(d, 99.9)


def test_noisy_depth_close_to_mesh_with_growing_error(small_sequence):
    ds = open_dataset(small_sequence)
    f = ds[5]
    invalid = (f.depth == 0).mean()
    assert 0.0005 < invalid < 0.2                                # holes at edges and grazing angles
    d = mesh_distance(small_sequence / 'gt_mesh.ply', backproject(f))
    assert np.median(d) < 0.01 and np.median(d) > 1e-4


def test_noise_model_grows_with_depth():
    rng = np.random.default_rng(0)
    errs = []
    for z in (1.0, 3.0):
        d = np.full((100, 100), z, np.float32)
        n = kinect_depth_noise(d, np.ones_like(d), rng, dropout=0.0)
        valid = n > 0
        errs.append(np.abs(n[valid] - z).mean())
        step = 0.00285 * z * z
        q = n[valid] / step
        assert np.allclose(q, np.round(q), atol=1e-3)            # disparity-like quantisation
    assert errs[1] > 3 * errs[0]


def test_trajectory_is_a_loop_with_rotation():
    P = loop_trajectory(300)
    steps = np.linalg.norm(np.diff(P[:, :3, 3], axis=0), axis=1)
    closing = np.linalg.norm(P[0, :3, 3] - P[-1, :3, 3])
    assert closing < 2 * steps.max()                             # comes back to where it started
    assert steps.sum() > 5.0 and steps.max() < 0.06
    fwd = P[:, :3, 2]
    yaw = np.unwrap(np.arctan2(fwd[:, 1], fwd[:, 0]))
    assert abs(yaw[-1] - yaw[0]) > np.deg2rad(330)               # the view turns all the way round
    for T in P[::37]:
        R = T[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)


def test_views_have_photometric_gradients_and_corners():
    """Every view of the bundled resolution has gradients (tracking); every view of the bundled bag, the
    images place recognition gets, has ORB corners. Corners are counted on the bag, not on a fresh render:
    Open3D's ray casts differ between CPUs at object edges (a render here differs from the one the bag was
    made from in a quarter of its pixels), and one view's corner count with them (76 here, 115 in the bag)."""
    spec = SequenceSpec(width=320, height=240)
    r = RoomRenderer(build_room(0), spec.intrinsics())
    for T in loop_trajectory(300)[::30]:
        rgb, depth, _ = r.render(T)
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        mag = np.hypot(cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1))
        assert (mag > 20).mean() > 0.05
    orb = cv2.ORB_create(1000)
    frames, _ = read_bag_frames(BUNDLED_BAG)
    for frame in frames[::30]:
        assert len(orb.detect(cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2GRAY), None)) > 80, frame.index
