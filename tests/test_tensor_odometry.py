"""The tensor odometry on pyramids made here: Open3D's pyramid, Open3D's steps, and results that repeat in another
process, which Open3D's own multi-scale call does not (docs/deviations.md 47)."""
import os
import subprocess
import sys

import numpy as np
import open3d as o3d
import open3d.core as o3c

from loopy_tracker.motion_prior import MotionPrior
from loopy_tracker.tensor_odometry import FramePyramid, hybrid_odometry

from conftest import BUNDLED_BAG

CRITERIA = [o3d.t.pipelines.odometry.OdometryConvergenceCriteria(n) for n in (10, 5, 3)]
PARAMS = o3d.t.pipelines.odometry.OdometryLossParams()

# the chained odometry of the bag's first frames, printed as exact hex floats
CHAIN = f"""
import os
os.sched_setaffinity(0, [min(os.sched_getaffinity(0))])     # one CPU, as the nodes in lockstep
import numpy as np, open3d as o3d
from loopy_msgs_py.bags.bag_io import read_bag_frames
from loopy_tracker.tensor_odometry import FramePyramid, hybrid_odometry
crit = [o3d.t.pipelines.odometry.OdometryConvergenceCriteria(n) for n in (10, 5, 3)]
params = o3d.t.pipelines.odometry.OdometryLossParams()
frames, _ = read_bag_frames({str(BUNDLED_BAG)!r})
pyr = [FramePyramid(f.rgb, f.depth, f.intrinsics.K, 3, 6.0, params.depth_outlier_trunc) for f in list(frames)[:8]]
print(' '.join(float(v).hex() for i in range(1, len(pyr))
               for v in hybrid_odometry(pyr[i], pyr[i - 1], np.eye(4), crit, params)[0].ravel()))
"""


def test_intensity_pyramid_is_open3ds(bag_frames):
    """Each level is Open3D's PyrDown of the one before (to 1 ulp), so the steps see what Open3D's would."""
    f = bag_frames[0][1]
    pyr = FramePyramid(f.rgb, f.depth, f.intrinsics.K, 3, 6.0, PARAMS.depth_outlier_trunc)
    fine = o3d.t.geometry.Image(pyr.levels[-1]['intensity'])
    mid = pyr.levels[-2]['intensity'].numpy()
    assert mid.shape == (f.rgb.shape[0] // 2, f.rgb.shape[1] // 2, 1)
    assert np.abs(fine.pyrdown().as_tensor().numpy() - mid).max() < 1e-6
    assert np.allclose(pyr.levels[-2]['K'].numpy()[:2], f.intrinsics.K[:2] / 2)


def test_steps_agree_with_open3ds_multi_scale_call(bag_frames):
    """Frame to frame, the bag's steps are 17 to 19 mm: measured, four of five agree with Open3D's own call to
    3 um, and one by 0.21 mm, where one pixel's inlier test differs (their fitness by 2e-4); Open3D's call
    itself varies between runs by up to 1.4e-4 in a pose's entries (40 frames)."""
    frames, _ = bag_frames
    K = o3c.Tensor(frames[0].intrinsics.K.astype(np.float64))
    pyr = [FramePyramid(f.rgb, f.depth, f.intrinsics.K, 3, 6.0, PARAMS.depth_outlier_trunc) for f in frames]

    def rgbd(f):
        depth = np.where(np.isfinite(f.depth), f.depth, 0).astype(np.float32)
        return o3d.t.geometry.RGBDImage(o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(f.rgb))),
                                        o3d.t.geometry.Image(o3c.Tensor(depth)))
    gaps = []
    for k in range(1, len(frames)):
        ours, fitness = hybrid_odometry(pyr[k], pyr[k - 1], np.eye(4), CRITERIA, PARAMS)
        theirs = o3d.t.pipelines.odometry.rgbd_odometry_multi_scale(
            rgbd(frames[k]), rgbd(frames[k - 1]), K, o3c.Tensor(np.eye(4)), 1.0, 6.0, CRITERIA,
            o3d.t.pipelines.odometry.Method.Hybrid)
        gaps.append(np.linalg.norm(ours[:3, 3] - theirs.transformation.numpy()[:3, 3]))
        assert abs(fitness - theirs.fitness) < 0.01, k
    assert max(gaps) < 5e-4 and np.median(gaps) < 1e-5, gaps


def test_odometry_repeats_to_the_bit_in_another_process():
    env = dict(os.environ, OMP_NUM_THREADS='1')
    runs = [subprocess.run([sys.executable, '-c', CHAIN], env=env, capture_output=True, text=True, timeout=300)
            for _ in range(2)]
    for r in runs:
        assert r.returncode == 0, r.stderr[-2000:]
    assert runs[0].stdout.split() == runs[1].stdout.split()
    assert len(runs[0].stdout.split()) == 7 * 16


def test_after_dropped_frames_the_coarse_level_reaches_a_wide_step(bag_frames):
    """Frames 0 to 5 of the bundled bag (8.6 cm, 5.2 deg; a live tracker that dropped 4), from no motion:
    10 coarse iterations stop in another basin (measured 10.9 cm off), the 30 run after drops reach it (2 mm)."""
    frames, gt = bag_frames
    true = (np.linalg.inv(gt[0]) @ gt[5])[:3, 3]
    errors = {}
    for after_drops in (False, True):
        prior = MotionPrior('odometry', 'tensor')
        prior.guess(frames[0].rgb, frames[0].depth, frames[0].intrinsics, [])
        T = prior.guess(frames[5].rgb, frames[5].depth, frames[5].intrinsics, [np.eye(4)], after_drops=after_drops)
        errors[after_drops] = float(np.linalg.norm(T[:3, 3] - true))
    assert errors[False] > 0.05 and errors[True] < 0.01, errors


def test_after_dropped_frames_the_model_prior_aligns_from_the_tensor_odometry(bag_frames):
    """The presets' model prior aligns from the legacy odometry, which fails on the wide step 0 to 5 from no
    motion (measured: the model then ends 2.4 cm off); after drops it aligns from the tensor one (1.1 cm)."""
    frames, gt = bag_frames
    true = (np.linalg.inv(gt[0]) @ gt[5])[:3, 3]
    for after_drops, failures in ((False, 1), (True, 0)):
        prior = MotionPrior('odometry', 'model', guess='legacy', guess_after_drops='tensor')
        prior.guess(frames[0].rgb, frames[0].depth, frames[0].intrinsics, [])
        T = prior.guess(frames[5].rgb, frames[5].depth, frames[5].intrinsics, [np.eye(4)], after_drops=after_drops)
        assert prior.odometry_failures == failures, after_drops
    assert np.linalg.norm(T[:3, 3] - true) < 0.015
