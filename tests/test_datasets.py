"""Readers on tiny folders written in each dataset's own layout."""
import cv2
import numpy as np
import pytest

from loopy_msgs_py.datasets import open_dataset
from loopy_msgs_py.datasets.open import detect_layout

rng = np.random.default_rng(0)
H, W = 12, 16


def write_pair(folder, name_rgb, name_depth, depth_m, factor):
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    (folder / name_rgb).parent.mkdir(parents=True, exist_ok=True)
    (folder / name_depth).parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(folder / name_rgb), rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 100])
    assert cv2.imwrite(str(folder / name_depth), np.rint(depth_m * factor).astype(np.uint16))
    return rgb


def test_tum_association_lists_and_jpg(tmp_path):
    root = tmp_path / 'rgbd_dataset_freiburg1_desk'
    depth = np.full((H, W), 1.5, np.float32)
    depth[0, 0] = 0.0
    stamps_rgb = [10.00, 10.033, 10.066, 10.5]
    stamps_depth = [10.01, 10.04, 10.07, 10.9]          # the last colour frame has no depth within 0.08 s
    rgb_lines, depth_lines = [], []
    for i, (sr, sd) in enumerate(zip(stamps_rgb, stamps_depth)):
        write_pair(root, f'rgb/{sr:.6f}.jpg', f'depth/{sd:.6f}.png', depth + i * 0.1, 5000)
        rgb_lines.append(f'{sr:.6f} rgb/{sr:.6f}.jpg')
        depth_lines.append(f'{sd:.6f} depth/{sd:.6f}.png')
    (root / 'rgb.txt').write_text('# colour\n' + '\n'.join(rgb_lines))
    (root / 'depth.txt').write_text('# depth\n' + '\n'.join(depth_lines))
    (root / 'groundtruth.txt').write_text('# gt\n10.000 1 2 3 0 0 0 1\n10.040 1 2 3.5 0 0 0.7071068 0.7071068\n')
    ds = open_dataset(root)
    assert detect_layout(root) == 'tum' and len(ds) == 3
    assert ds.intrinsics.fx == 517.3                          # freiburg1 from the folder name
    f = ds[1]
    assert f.stamp == pytest.approx(10.033) and f.rgb.shape == (H, W, 3) and f.rgb.dtype == np.uint8
    np.testing.assert_allclose(f.depth[1:, 1:], 1.6, atol=2e-4)
    assert ds[0].depth[0, 0] == 0.0                             # 0 stays invalid
    np.testing.assert_allclose(ds[0].gt_pose[:3, 3], [1, 2, 3])
    np.testing.assert_allclose(ds[1].gt_pose[:3, 3], [1, 2, 3.5])      # nearest GT within max_dt
    np.testing.assert_allclose(ds[1].gt_pose[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(ds[2].gt_pose[:3, 3], [1, 2, 3.5])      # 26 ms away: still within 0.08 s
    (root / 'groundtruth.txt').write_text('11.0 0 0 0 0 0 0 1\n')
    assert all(f.gt_pose is None for f in open_dataset(root)) and not open_dataset(root).has_ground_truth
    with pytest.raises(IndexError):
        ds[3]


def test_tum_needs_intrinsics(tmp_path):
    root = tmp_path / 'mine'
    write_pair(root, 'rgb/1.0.png', 'depth/1.0.png', np.ones((H, W)), 5000)
    (root / 'rgb.txt').write_text('1.0 rgb/1.0.png\n')
    (root / 'depth.txt').write_text('1.0 depth/1.0.png\n')
    with pytest.raises(ValueError, match='intrinsics'):
        open_dataset(root)
    (root / 'intrinsics.yaml').write_text('{width: 16, height: 12, fx: 10, fy: 11, cx: 7.5, cy: 5.5}')
    assert open_dataset(root).intrinsics.fy == 11


def test_replica_nice_slam_layout(tmp_path):
    root = tmp_path / 'room0'
    poses = []
    for i in range(3):
        write_pair(root, f'results/frame{i:06d}.jpg', f'results/depth{i:06d}.png', np.full((H, W), 2.0 + i), 6553.5)
        T = np.eye(4)
        T[:3, 3] = [i, 0, 0]
        poses.append(T.reshape(-1))
    np.savetxt(root / 'traj.txt', np.array(poses))
    ds = open_dataset(root)
    assert detect_layout(root) == 'replica' and len(ds) == 3
    assert ds.intrinsics.fx == 600.0 and ds.intrinsics.width == 1200
    np.testing.assert_allclose(ds[2].depth, 4.0, atol=1e-3)
    np.testing.assert_allclose(ds[2].gt_pose[:3, 3], [2, 0, 0])
    assert ds[1].stamp == pytest.approx(1 / 30)


def test_scannet_layout_with_invalid_pose(tmp_path):
    root = tmp_path / 'scene0000_00'
    for i in range(3):
        write_pair(root, f'color/{i}.jpg', f'depth/{i}.png', np.full((H, W), 1.25), 1000)
        pose = np.eye(4) if i != 1 else np.full((4, 4), -np.inf)
        pose[0, 3] = i if i != 1 else -np.inf
        (root / 'pose').mkdir(exist_ok=True)
        np.savetxt(root / 'pose' / f'{i}.txt', pose)
    (root / 'intrinsic').mkdir()
    K = np.eye(4)
    K[0, 0], K[1, 1], K[0, 2], K[1, 2] = 577.6, 578.7, 7.5, 5.5
    np.savetxt(root / 'intrinsic' / 'intrinsic_depth.txt', K)
    ds = open_dataset(root)
    assert detect_layout(root) == 'scannet' and len(ds) == 3
    assert (ds.intrinsics.width, ds.intrinsics.height, ds.intrinsics.fx) == (W, H, 577.6)
    np.testing.assert_allclose(ds[0].depth, 1.25)
    assert ds[1].gt_pose is None and ds[2].gt_pose[0, 3] == 2


def test_unknown_layout(tmp_path):
    with pytest.raises(ValueError, match='not a TUM'):
        open_dataset(tmp_path)
