import json

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial.transform import Rotation

from conftest import run_exe
from loopy_msgs_py.evaluation.image_metrics import psnr, ssim
from loopy_msgs_py.evaluation.mesh_metrics import cull_to_views, depth_l1, mesh_metrics
from loopy_msgs_py.evaluation.plot import plot_trajectory_top_down
from loopy_msgs_py.evaluation.trajectory_metrics import (evaluate_trajectory, read_tum_trajectory,
                                                         umeyama_rigid, write_tum_trajectory)
from loopy_msgs_py.synthetic.trajectory import loop_trajectory


def drifted(poses, seed=0, sigma=0.003):
    rng = np.random.default_rng(seed)
    est = poses.copy()
    est[:, :3, 3] += np.cumsum(rng.normal(0, sigma, (len(poses), 3)), axis=0)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler('xyz', [12, -40, 75], degrees=True).as_matrix()
    T[:3, 3] = [2.0, -1.0, 0.5]
    return T @ est, T


def test_umeyama_recovers_rigid_transform():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(50, 3))
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=3).as_matrix()
    T[:3, 3] = [1, 2, 3]
    np.testing.assert_allclose(umeyama_rigid(src, src @ T[:3, :3].T + T[:3, 3]), T, atol=1e-10)


def test_sim3_alignment_reports_a_shrunk_trajectory():
    """A trajectory shrunk by 3 % needs a scale of 1/0.97; rigid ATE sees the shrink, Sim(3) ATE does not."""
    gt = loop_trajectory(100)
    s = np.arange(100) / 30
    est = gt.copy()
    est[:, :3, 3] *= 0.97
    r = evaluate_trajectory(s, est, s, gt)
    assert abs(r.sim3_scale - 1 / 0.97) < 1e-6 and r.ate_rmse_sim3_m < 1e-9 and r.ate_rmse_m > 1e-3


def test_ate_of_transformed_ground_truth_is_zero():
    gt = loop_trajectory(100)
    s = np.arange(100) / 30
    _, T = drifted(gt)
    r = evaluate_trajectory(s, T @ gt, s, gt)
    assert r.ate_rmse_m < 1e-9 and r.rpe_trans_rmse_m < 1e-9 and r.matched == 100


def test_ate_matches_evo(tmp_path):
    from evo.core import metrics, sync
    from evo.tools import file_interface
    gt = loop_trajectory(300)
    stamps = 1700000000.0 + np.arange(300) / 30
    est, _ = drifted(gt)
    write_tum_trajectory(tmp_path / 'gt.txt', stamps, gt)
    write_tum_trajectory(tmp_path / 'est.txt', stamps[::2] + 0.004, est[::2])   # subsampled, offset stamps
    ours = evaluate_trajectory(*read_tum_trajectory(tmp_path / 'est.txt'), *read_tum_trajectory(tmp_path / 'gt.txt'))
    ref = file_interface.read_tum_trajectory_file(str(tmp_path / 'gt.txt'))
    est_t = file_interface.read_tum_trajectory_file(str(tmp_path / 'est.txt'))
    ref, est_t = sync.associate_trajectories(ref, est_t, max_diff=0.02)
    est_t.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est_t))
    evo_rmse = ape.get_statistic(metrics.StatisticsType.rmse)
    assert ours.matched == 150
    assert ours.ate_rmse_m > 0.01                       # a real drift, not a trivial zero
    assert abs(ours.ate_rmse_m - evo_rmse) < 1e-6


def test_too_few_matches_is_an_error():
    gt = loop_trajectory(10)
    with pytest.raises(ValueError, match='match in time'):
        evaluate_trajectory(np.arange(10) + 100.0, gt, np.arange(10), gt)


def test_plot_written(tmp_path):
    gt = loop_trajectory(60)
    est, _ = drifted(gt)
    r = evaluate_trajectory(np.arange(60), est, np.arange(60), gt)
    out = plot_trajectory_top_down(r, tmp_path / 'traj.png')
    assert out.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'


@pytest.fixture(scope='module')
def room_mesh(tmp_path_factory):
    from loopy_msgs_py.synthetic.room import build_room
    return build_room(0).gt_mesh()


def test_mesh_metrics_identity_shift_and_icp(room_mesh):
    same = mesh_metrics(room_mesh, room_mesh, n_points=50_000)
    assert same['f1_1cm'] > 0.999 and same['accuracy_m'] < 1e-3
    shifted = o3d.geometry.TriangleMesh(room_mesh).translate((0.02, -0.015, 0.0))
    no_icp = mesh_metrics(shifted, room_mesh, n_points=50_000, icp=False)
    assert no_icp['f1_1cm'] < 0.8 and no_icp['accuracy_m'] > 0.005
    with_icp = mesh_metrics(shifted, room_mesh, n_points=50_000)
    assert with_icp['f1_1cm'] > 0.98
    np.testing.assert_allclose(np.array(with_icp['icp_alignment'])[:3, 3], [-0.02, 0.015, 0.0], atol=2e-3)


def square(size: float, z: float) -> o3d.geometry.TriangleMesh:
    """A size x size square facing the z axis at depth z, centred on it, in two triangles."""
    h = size / 2
    v = np.array([[-h, -h, z], [h, -h, z], [h, h, z], [-h, h, z]])
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector([[0, 1, 2], [0, 2, 3]]))


def test_culling_keeps_what_a_camera_saw():
    """A 0.5 m square at 2 m shadows 1 m^2 of a 2 m square at 4 m; a square behind the camera is unseen.
    Seen: 0.25 + 4 - 1 = 3.25 m^2, less at most a 5 cm strip (the triangles' size) along the shadow's 4 m edge,
    where a triangle with a vertex in the shadow is culled."""
    from loopy_msgs_py.camera_model import Intrinsics
    mesh = square(0.5, 2.0) + square(2.0, 4.0) + square(2.0, -2.0)
    culled = cull_to_views(mesh, np.eye(4)[None], Intrinsics(64, 48, 40.0, 40.0, 31.5, 23.5))
    assert 3.25 - 4 * 0.05 <= culled.get_surface_area() <= 3.25 + 1e-6, culled.get_surface_area()
    assert np.asarray(culled.vertices)[:, 2].min() > 0


def test_mesh_metrics_partial_reconstruction_lowers_recall(room_mesh):
    half = o3d.geometry.TriangleMesh(room_mesh)
    tri = np.asarray(half.triangles)
    centres = np.asarray(half.vertices)[tri].mean(axis=1)
    half.remove_triangles_by_mask(centres[:, 0] > 0.5)
    r = mesh_metrics(half, room_mesh, n_points=50_000, icp=False)
    assert r['precision_1cm'] > 0.99 and r['recall_1cm'] < 0.8


def test_depth_l1(room_mesh):
    assert depth_l1(room_mesh, room_mesh, n_views=10) < 1e-5
    lifted = o3d.geometry.TriangleMesh(room_mesh).translate((0.0, 0.0, 0.03))
    assert 0.005 < depth_l1(lifted, room_mesh, n_views=10) < 0.05


def test_psnr_ssim():
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:60, 0:80]
    img = np.stack([xx * 3, yy * 4, (xx + yy) * 2], -1).astype(np.uint8)
    assert psnr(img, img) == float('inf') and ssim(img, img) == pytest.approx(1.0)
    noisy = np.clip(img.astype(int) + rng.normal(0, 10, img.shape), 0, 255).astype(np.uint8)
    assert 25 < psnr(noisy, img) < 35 and ssim(noisy, img) < 0.95


def test_loopy_eval_cli_against_bag(tmp_path, small_bag, small_sequence):
    gt_s, gt_p = read_tum_trajectory(small_sequence / 'groundtruth.txt')
    est, _ = drifted(gt_p, sigma=0.01)
    write_tum_trajectory(tmp_path / 'est.txt', gt_s, est)
    r = run_exe('loopy-eval', '--traj', str(tmp_path / 'est.txt'), '--gt', str(small_bag),
                '--plot', str(tmp_path / 'p.png'), '--out', str(tmp_path / 'report.json'),
                '--mesh', str(small_sequence / 'gt_mesh.ply'), '--gt-mesh', str(small_sequence / 'gt_mesh.ply'),
                '--depth-views', '5', '--mesh-points', '20000')
    report = json.loads((tmp_path / 'report.json').read_text())
    assert report == json.loads(r.stdout)
    direct = evaluate_trajectory(gt_s, est, gt_s, gt_p)
    assert report['ate_rmse_m'] == pytest.approx(direct.ate_rmse_m, abs=1e-9)
    assert report['poses_matched'] == 24 and report['f1_1cm'] > 0.99
    assert (tmp_path / 'p.png').exists()
    bad = run_exe('loopy-eval', '--traj', str(tmp_path / 'est.txt'), check=False)
    assert bad.returncode == 2 and '--traj needs --gt' in bad.stderr
