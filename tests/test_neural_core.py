"""The Point-SLAM core on synthetic frames with exact ground truth (ROS-free)."""
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from loopy_mapper.decoders import Decoders, decoders_for, make_decoders
from loopy_mapper.frame import prepare_frame, r_add_from_gradient, sample_pixels
from loopy_mapper.mapping import Mapper, world_rays
from loopy_mapper.neural_point_cloud import NeuralPointCloud, weighted_rows
from loopy_mapper.rendering import render_rays
from loopy_msgs_py.slam_config import load_preset
from loopy_msgs_py.synthetic.generate import SequenceSpec
from loopy_msgs_py.synthetic.renderer import RoomRenderer
from loopy_msgs_py.synthetic.room import build_room
from loopy_msgs_py.synthetic.trajectory import loop_trajectory
from loopy_tracker.tracking import FrameTracker

W, H = 160, 120


@pytest.fixture(scope='module', autouse=True)
def one_thread():
    """One torch thread for this module: with two, parallel reductions sum in a run-dependent order and the
    mapped fixture (hundreds of optimiser steps) differs from run to run; the solvers' results with it."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope='module')
def scene():
    """A room and path whose frames 0-24 see 3-D structure along every axis (6 boxes, 3 cylinders, camera
    35 deg outwards). With the bundled bag's settings frame 12 faces a flat wall, where translation along
    the wall is constrained by colour alone and tracking from 3 cm ends about 34 mm off (issue 3 notes)."""
    torch.manual_seed(0)
    spec = SequenceSpec(width=W, height=H)
    return (RoomRenderer(build_room(0, n_boxes=6, n_cylinders=3), spec.intrinsics()),
            loop_trajectory(300, outward_deg=35.0), spec.intrinsics())


@pytest.fixture(scope='module')
def mapped(scene):
    """Five frames mapped with their ground-truth poses; frame 10 is held back from mapping."""
    rend, P, intr = scene
    cfg = load_preset('cpu')
    cfg.points.add_pixels_uniform = 8000
    cfg.mapping.pixels = 3000
    dec = make_decoders()
    m = Mapper(cfg, dec)
    for j, i in enumerate(range(0, 25, 5)):
        rgb, depth, _ = rend.render(P[i])
        m.map(prepare_frame(rgb, depth, intr, cfg.points), P[i], i, iters=300 if j == 0 else 150, is_keyframe=True)
    return cfg, m


def frame_at(scene, cfg, i):
    rend, P, intr = scene
    rgb, depth, _ = rend.render(P[i])
    return prepare_frame(rgb, depth, intr, cfg.points)


def test_mapping_five_frames_depth_l1_under_1cm_on_held_back_pixels(scene, mapped):
    cfg, m = mapped
    P = scene[1]
    f = frame_at(scene, cfg, 12)                       # never mapped
    pix = sample_pixels(f, 3000, np.random.default_rng(7))
    o, d = world_rays(f, P[12], pix)
    with torch.no_grad():
        res = render_rays(m.cloud, m.decoders, o, d, f.depth[torch.as_tensor(pix)], 2 * f.r_add[pix], cfg.render)
    assert res.valid.float().mean() > 0.95
    err = (res.depth - f.depth[torch.as_tensor(pix)]).abs()[res.valid]
    assert err.mean() < 0.01, float(err.mean())
    # a map that knows nothing renders far worse: the fresh-feature baseline
    blank = NeuralPointCloud.from_state({**m.cloud.state(), 'f_geo': np.random.default_rng(0).normal(
        0, 0.1, m.cloud.f_geo.shape).astype(np.float32)})
    with torch.no_grad():
        res0 = render_rays(blank, m.decoders, o, d, f.depth[torch.as_tensor(pix)], 2 * f.r_add[pix], cfg.render)
    assert (res0.depth - f.depth[torch.as_tensor(pix)]).abs()[res0.valid].mean() > 2 * err.mean()


def perturbed_start(scene, cfg, i=12):
    """Frame i and a start 3 cm / 3 deg off its true pose."""
    P = scene[1]
    T0 = P[i].copy()
    axis = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    T0[:3, :3] = Rotation.from_rotvec(np.deg2rad(3) * axis).as_matrix() @ T0[:3, :3]
    T0[:3, 3] += np.array([0.03, 0.0, 0.0])
    return frame_at(scene, cfg, i), T0, P[i]


def pose_error(T_true, T):
    E = np.linalg.inv(T_true) @ T
    return np.linalg.norm(E[:3, 3]), np.degrees(np.linalg.norm(Rotation.from_matrix(E[:3, :3]).as_rotvec()))


def test_tracking_converges_from_perturbed_start(scene, mapped):
    cfg, m = mapped
    f, T0, T_true = perturbed_start(scene, cfg)
    cfg.tracking.solver, cfg.tracking.iters, cfg.tracking.pixels, cfg.tracking.pixel_sampling = \
        'adam', 100, 5000, 'gradient'
    t_err, r_err = pose_error(T_true, FrameTracker(cfg).track(m.cloud, m.decoders, f, T0).T_wc)
    print(f'Adam: {t_err * 1000:.2f} mm, {r_err:.3f} deg')
    # 5000 pixels as the paper's TUM / ScanNet presets: over mapping seeds 0-2 this ended 0.7 to 2.2 mm off
    # (1500 pixels: 1.4 to 7.7 mm, the lowest-loss pose of a small sample scatters); measured again on
    # float32 maps 2.2, 2.8 and 3.6 mm, on the cpu preset's bfloat16 maps 3.4, 2.6 and 5.1 (docs/deviations.md 50)
    assert t_err < 0.005 and r_err < 0.5, (t_err, r_err)


def test_levenberg_marquardt_closes_most_of_a_perturbed_start_in_ten_iterations(scene, mapped):
    """The LM solver from the same start, 10 iterations (three step doublings, the default), on the tapered
    interpolation (docs/deviations.md 34): measured 2.62 mm / 0.014 deg on this (one-thread) fixture as an
    AVX-512 machine maps it, 5.72 mm / 0.046 deg as the same machine maps it with torch's AVX2 kernels and
    2.58 mm with its unvectorised ones (untapered: 18.5 and 18.2 mm, over the 1 cm bound); the 5 mm / 0.5 deg
    that Adam meets in 100 iterations (issue 10's target for it) is not met on the second, so this guards the
    1 cm it reaches on all three (docs/deviations.md 18). On the cpu preset's bfloat16 maps: 7.49 mm / 0.061
    deg; over mapping seeds 0-2, 7.5, 1.4 and 26 mm (float32: 4.4, 4.0 and 17.5 mm), so the 1 cm holds only
    for some maps in either precision (docs/deviations.md 50)."""
    cfg, m = mapped
    f, T0, T_true = perturbed_start(scene, cfg)
    cfg.tracking.solver, cfg.tracking.iters, cfg.tracking.pixels, cfg.tracking.pixel_sampling = \
        'gauss_newton', 10, 5000, 'gradient'
    r = FrameTracker(cfg).track(m.cloud, m.decoders, f, T0)
    t_err, r_err = pose_error(T_true, r.T_wc)
    print(f'LM: {t_err * 1000:.2f} mm, {r_err:.3f} deg, {r.iterations} iterations')
    assert r.converged and r.iterations <= 10
    assert t_err < 0.01 and r_err < 1.0, (t_err, r_err)


def test_gradients_reach_features_and_encodings_not_frozen_decoder(scene, mapped):
    cfg, m = mapped
    f = frame_at(scene, cfg, 12)
    pix = sample_pixels(f, 500, np.random.default_rng(1))
    cloud = NeuralPointCloud.from_state(m.cloud.state())
    cloud.f_geo.requires_grad_(True)
    cloud.f_col.requires_grad_(True)
    o, d = world_rays(f, scene[1][12], pix)
    res = render_rays(cloud, m.decoders, o, d, f.depth[torch.as_tensor(pix)], 2 * f.r_add[pix], cfg.render)
    loss = (res.depth - f.depth[torch.as_tensor(pix)]).abs().mean() + res.color.mean()
    for p in m.decoders.parameters():
        p.grad = None
    loss.backward()
    assert cloud.f_geo.grad.abs().sum() > 0 and cloud.f_col.grad.abs().sum() > 0
    assert m.decoders.geometry.pe.B.grad.abs().sum() > 0 and m.decoders.color.pe.B.grad.abs().sum() > 0
    frozen = m.decoders.mlp_parameters('geometry')
    assert frozen and all(not p.requires_grad and p.grad is None for p in frozen)
    assert all(p.requires_grad for p in m.decoders.mlp_parameters('color'))


def test_weighted_rows_is_the_weighted_sum_of_gathered_rows_and_its_gradients():
    g = torch.Generator().manual_seed(0)
    feats = torch.randn(50, 8, generator=g, requires_grad=True)
    index = torch.randint(0, 50, (200, 6), generator=g)
    weights = torch.rand(200, 6, generator=g, requires_grad=True)
    out = weighted_rows(feats, index, weights)
    ref = (weights[..., None] * feats[index]).sum(1)
    assert torch.allclose(out, ref, atol=1e-6)
    upstream = torch.randn(200, 8, generator=g)
    got = torch.autograd.grad(out, (feats, weights), upstream)
    want = torch.autograd.grad(ref, (feats, weights), upstream)
    assert all(torch.allclose(a, b, atol=1e-5) for a, b in zip(got, want))


def test_rays_without_neighbours_are_excluded():
    cfg = load_preset('cpu')
    cloud = NeuralPointCloud()
    cloud.add(np.array([[0.0, 0.0, 1.0], [0.01, 0.0, 1.0], [0.0, 0.01, 1.01]]), np.array(0.08))
    dec = Decoders()
    o = torch.zeros(2, 3)
    d = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])    # the second ray passes 0.7 m from every point
    res = render_rays(cloud, dec, o, d, torch.tensor([1.0, 1.0]), np.array([0.08, 0.08]), cfg.render)
    assert res.valid.tolist() == [True, False]
    assert res.depth[1] == 0.0                                 # empty samples have zero occupancy


def test_dynamic_resolution_and_point_adding(scene):
    rend, P, intr = scene
    cfg = load_preset('cpu')
    g = np.array([0.0, 0.05, 0.2, 0.4, 1.0])
    r = r_add_from_gradient(g, cfg.points)
    assert r[0] == r[1] == pytest.approx(0.08) and r[-1] == r[-2] == pytest.approx(0.02) and 0.02 < r[2] < 0.08
    m = Mapper(cfg, make_decoders())
    rgb, depth, _ = rend.render(P[0])
    f = prepare_frame(rgb, depth, intr, cfg.points)
    from loopy_mapper.mapping import add_points
    n1 = add_points(m.cloud, f, P[0], cfg, np.random.default_rng(0))
    assert n1 > 0 and n1 % 3 == 0
    n2 = add_points(m.cloud, f, P[0], cfg, np.random.default_rng(1))
    assert n2 < 0.2 * n1                                       # the same view adds few new points
    nb = m.cloud.neighbours(m.cloud.positions[:50], 0.04)
    assert (nb.count >= 1).all()


def test_decoders_round_trip_as_typed_arrays(tmp_path):
    a = Decoders(seed=3)
    a.save(tmp_path / 'd.safetensors')
    b = Decoders(seed=4).load(tmp_path / 'd.safetensors')
    x, f = torch.randn(10, 3), torch.randn(10, 32)
    assert torch.equal(a.occupancy_logit(x, f), b.occupancy_logit(x, f)) and torch.equal(a.rgb(x, f), b.rgb(x, f))
    assert (tmp_path / 'd.safetensors').read_bytes()[8:9] == b'{'     # a JSON header, not a pickle


@pytest.mark.parametrize('tilt_deg, precision', [(0.0, 'float32'), (30.0, 'float32'), (30.0, 'bfloat16')])
def test_rendered_depth_of_a_mapped_wall_is_unbiased(tilt_deg, precision):
    """A scale bias would show here first (issue 10): a textured wall with Kinect-like noise, mapped from two
    views at their true poses and rendered from a third, renders its true depth to 1 mm in the median
    (measured +0.01 mm facing the camera and -0.46 mm tilted 30 deg; -0.19 and -1.56 mm before the
    composite was normalised, docs/deviations.md 29). Mapped with bfloat16 matmuls (docs/deviations.md 50)
    too."""
    from loopy_mapper.rendering import render_frame
    from loopy_msgs_py.camera_model import Intrinsics
    from loopy_msgs_py.synthetic.noise import kinect_depth_noise
    from test_graph_core import pose
    torch.manual_seed(0)
    cfg = load_preset('cpu')
    cfg.mapping.precision = precision
    intr = Intrinsics(160, 120, 138.5, 138.5, 79.5, 59.5)
    rng = np.random.default_rng(0)
    rgb = (rng.uniform(0, 1, (30, 40, 3)) * 255).astype(np.uint8).repeat(4, 0).repeat(4, 1)
    n = np.array([np.sin(np.radians(tilt_deg)), 0.0, np.cos(np.radians(tilt_deg))])

    def wall_depth(T):
        rays = intr.pixel_rays(np.float64).reshape(-1, 3) @ T[:3, :3].T
        return ((2.0 - n @ T[:3, 3]) / (rays @ n)).reshape(intr.height, intr.width).astype(np.float32)

    dec = decoders_for(cfg)
    mapper = Mapper(cfg, dec)
    for k, T in enumerate([pose(), pose((-0.05, 0.02, 0))]):
        depth = kinect_depth_noise(wall_depth(T), np.ones((intr.height, intr.width)), rng)
        mapper.map(prepare_frame(rgb, depth, intr, cfg.points), T, k, iters=200 if k == 0 else 30, is_keyframe=True)
    T = pose((0.04, -0.02, -0.1))
    truth = wall_depth(T)
    observed = kinect_depth_noise(truth, np.ones_like(truth), rng)
    depth, _, valid = render_frame(mapper.cloud, dec, prepare_frame(rgb, observed, intr, cfg.points), T, cfg.render,
                                   with_color=False)
    residual = (depth - truth)[valid]
    assert valid.mean() > 0.95
    assert abs(np.median(residual)) < 1e-3, np.median(residual)


def test_bfloat16_matmuls_decode_and_differentiate_as_float32_does():
    """Under ``computing_in(bfloat16)`` the decoders return float32 for any row count (padded inside to
    ROW_BUCKET rows), within bfloat16's rounding of the float32 result, and their feature gradients point
    the same way."""
    from loopy_mapper.decoders import ROW_BUCKET, mapping_dtype
    assert mapping_dtype('float32', 'cpu') is None and mapping_dtype('bfloat16', 'cpu') is torch.bfloat16
    with pytest.raises(ValueError):
        mapping_dtype('half', 'cpu')
    dec = make_decoders(color_hidden=32)
    g = torch.Generator().manual_seed(0)
    x = torch.rand(ROW_BUCKET + 37, 3, generator=g) * 4 - 2        # a room's coordinates, m
    f = (torch.randn(len(x), 32, generator=g) * 0.1).requires_grad_(True)
    outs = []
    for dtype in (None, torch.bfloat16):
        with dec.computing_in(dtype):
            logit, rgb = dec.occupancy_logit(x, f), dec.rgb(x, f)
        grad, = torch.autograd.grad(logit.sum() + rgb.sum(), f)
        outs.append((logit, rgb, grad))
    (l32, c32, g32), (l16, c16, g16) = outs
    assert l16.dtype == c16.dtype == torch.float32 and l16.shape == l32.shape and c16.shape == c32.shape
    assert (l16 - l32).abs().max() < 0.02 * l32.abs().max() and (c16 - c32).abs().max() < 0.02
    assert torch.nn.functional.cosine_similarity(g16.reshape(-1), g32.reshape(-1), dim=0) > 0.99
    assert dec.geometry.compute_dtype is None and dec.color.compute_dtype is None     # restored after the block


def test_surface_depth_is_the_first_half_occupancy_crossing():
    from loopy_mapper.rendering import surface_depth
    z = torch.tensor([[1.0, 1.1, 1.2, 1.3, 1.4]] * 3)
    alpha = torch.tensor([[0.0, 0.2, 0.8, 1.0, 1.0],      # crosses between 1.1 and 1.2: at 1.15
                          [0.9, 1.0, 1.0, 1.0, 1.0],      # already occupied at the band start: none
                          [0.0, 0.1, 0.2, 0.3, 0.4]])     # never occupied: none
    d = surface_depth(alpha, z)
    assert torch.isclose(d[0], torch.tensor(1.15)) and torch.isnan(d[1:]).all()


def test_surface_depth_follows_the_camera_and_its_loss_moves_it_onto_the_wall():
    """Issue 10's tracking depth (tracking_depth 'surface', mapping_surface_weight): on a wall with Kinect-like
    noise mapped from two views, the occupancy's 0.5 crossing rendered from a third view moves with the camera
    more nearly one to one than the composite of the band's 5 samples (measured gain 0.86 against 0.73: a
    depth bias of the composite shows up in the pose enlarged by 1 / gain), and mapping with its loss moves the
    crossing onto the wall (median -4.8 mm without the loss, -1.7 mm with it here; -0.1 mm on the bundled
    bag's unmapped views, docs/deviations.md 31)."""
    from loopy_msgs_py.camera_model import Intrinsics
    from loopy_msgs_py.synthetic.noise import kinect_depth_noise
    from test_graph_core import pose
    intr = Intrinsics(160, 120, 138.5, 138.5, 79.5, 59.5)

    def wall_depth(T):
        rays = intr.pixel_rays(np.float64).reshape(-1, 3) @ T[:3, :3].T
        return ((2.0 - T[2, 3]) / rays[:, 2]).reshape(intr.height, intr.width).astype(np.float32)

    def measure(surface_weight):
        torch.manual_seed(0)
        cfg = load_preset('cpu', {'mapping_surface_weight': surface_weight})
        rng = np.random.default_rng(0)
        rgb = (rng.uniform(0, 1, (30, 40, 3)) * 255).astype(np.uint8).repeat(4, 0).repeat(4, 1)
        dec = decoders_for(cfg)
        mapper = Mapper(cfg, dec)
        for k, T in enumerate([pose(), pose((-0.05, 0.02, 0))]):
            depth = kinect_depth_noise(wall_depth(T), np.ones((intr.height, intr.width)), rng)
            mapper.map(prepare_frame(rgb, depth, intr, cfg.points), T, k, iters=200 if k == 0 else 30,
                       is_keyframe=True)
        T = pose((0.04, -0.02, -0.1))
        truth = torch.from_numpy(wall_depth(T).reshape(-1))
        frame = prepare_frame(rgb, kinect_depth_noise(wall_depth(T), np.ones((intr.height, intr.width)), rng),
                              intr, cfg.points)
        idx = torch.arange(0, intr.width * intr.height, 3)

        def render(dz):
            t = torch.tensor(T[:3, 3] + T[:3, 2] * dz, dtype=torch.float32)
            with torch.no_grad():
                return render_rays(mapper.cloud, dec, t.expand(len(idx), 3),
                                   frame.dirs_cam[idx] @ torch.tensor(T[:3, :3], dtype=torch.float32).T,
                                   frame.depth[idx], 2 * frame.r_add[idx.numpy()], cfg.render, with_color=False,
                                   surface=True)
        near, at, far = render(-4e-3), render(0.0), render(4e-3)
        ok = at.valid & torch.isfinite(near.surface) & torch.isfinite(at.surface) & torch.isfinite(far.surface)
        return (float(ok.float().mean()), float(((near.surface - far.surface) / 8e-3)[ok].median()),
                float(((near.depth - far.depth) / 8e-3)[ok].median()), float((at.surface - truth[idx])[ok].median()))
    ok, gain_surface, gain_composite, bias = measure(1.0)
    _, _, _, bias_without = measure(0.0)
    assert ok > 0.9 and gain_surface > gain_composite + 0.05, (ok, gain_surface, gain_composite)
    assert abs(bias) < 2.5e-3 and bias_without < -3.5e-3, (bias, bias_without)


def test_interpolated_features_are_continuous_where_the_nearest_points_change():
    """A query sliding along a line changes its K nearest points and the points within its radius many times;
    tapered to zero at the (K+1)-th point or the radius, the features never jump (untapered, a point entering
    brings its whole 1/d^2 weight: the roughness that stalled the pose solvers, docs/deviations.md 34)."""
    rng = np.random.default_rng(0)
    cloud = NeuralPointCloud(4)
    cloud.add(rng.uniform(-0.1, 0.1, (400, 3)), 0.06)
    x = torch.from_numpy(np.linspace([-0.08, -0.01, 0.0], [0.08, 0.01, 0.0], 20001).astype(np.float32))
    nb = cloud.neighbours(x.numpy(), 0.03, k=4)
    switches = int((nb.index[1:] != nb.index[:-1]).any(1).sum())
    f = cloud.interpolate(x, nb, cloud.f_geo).detach()
    step = (f[1:] - f[:-1]).norm(dim=1)
    assert switches > 50
    # 8 um steps: measured max / median 15.5 tapered, 3800 untapered (a jump is of the features' own scale)
    assert float(step.max()) < 100 * float(step.median()), (float(step.max()), float(step.median()))


def test_colour_at_the_highest_weight_samples_decodes_only_those(scene, mapped):
    """color_samples k: the colour decoder sees k samples per ray, the rendered colour stays a convex mix of
    decoded colours near the full render, and k = samples is the full render."""
    import dataclasses
    cfg, m = mapped
    f = frame_at(scene, cfg, 12)
    pix = sample_pixels(f, 500, np.random.default_rng(3))
    o, d = world_rays(f, scene[1][12], pix)
    seen = []
    rgb = m.decoders.rgb
    m.decoders.rgb = lambda x, feat: (seen.append(len(x)), rgb(x, feat))[1]
    try:
        def render(k):
            rc = dataclasses.replace(cfg.render, color_samples=k)
            with torch.no_grad():
                return render_rays(m.cloud, m.decoders, o, d, f.depth[torch.as_tensor(pix)], 2 * f.r_add[pix], rc)
        full, two, same = render(0), render(2), render(cfg.render.samples)
    finally:
        m.decoders.rgb = rgb
    assert seen[1] <= 2 * len(pix) < seen[0]
    torch.testing.assert_close(same.color, full.color)
    ok = full.valid & two.valid
    assert (two.color[ok] - full.color[ok]).abs().mean() < 0.05
    torch.testing.assert_close(two.depth, full.depth)
