"""End of capture (ROS-free): feature fusion, refinement, meshing, and the saved model's round trip."""
import numpy as np
import pytest
import torch
from safetensors.numpy import load_file

from loopy_mapper.decoders import Decoders
from loopy_mapper.finalize import StoredFrame, fuse_submaps, mesh_from_depth, refine, render_views
from loopy_mapper.mapping_session import MappingSession
from loopy_mapper.neural_point_cloud import NeuralPointCloud
from loopy_mapper.submap import SubmapSet
from loopy_mapper.decoders import make_decoders
from loopy_msgs_py.mapping_schedule import MappingSchedule
from loopy_msgs_py.slam_config import load_preset
from loopy_msgs_py.synthetic.generate import SequenceSpec
from loopy_msgs_py.synthetic.renderer import RoomRenderer
from loopy_msgs_py.synthetic.room import build_room
from loopy_msgs_py.synthetic.trajectory import loop_trajectory


def test_fusion_averages_chains_of_corresponding_points_across_submaps():
    cfg = load_preset('cpu')
    subs = SubmapSet(cfg, make_decoders())
    from test_graph_core import flat_frame, pose
    frame = flat_frame(2.0)
    a = subs.start(frame, pose(), 0, 0.0)
    a.cloud.add(np.array([[0.0, 0.0, 2.0], [0.2, 0.0, 2.0], [9.0, 0.0, 2.0]]), np.full(3, 0.08))
    b = subs.start(frame, pose(), 5, 0.5)          # inherits points 0 and 1 of a (point 2 is out of view)
    c = subs.start(frame, pose(), 9, 0.9)          # inherits b's copies: chains a -> b -> c
    assert len(b.inherited) == 2 and len(c.inherited) == 2
    b.cloud.f_geo[:] += 1.0                        # the copies were optimised differently since
    c.cloud.f_geo[:] += 2.0
    shift = pose((0.0, 0.3, 0.0))
    subs.apply_corrections({1: shift, 2: shift})   # and a loop moved b and c
    fused, stats = fuse_submaps(subs.submaps)
    assert stats['points_before_fusion'] == 7 and stats['points_after_fusion'] == 3
    assert stats['model_bytes'] < stats['bytes_before_fusion']
    order = np.argsort(fused.positions[:, 0])
    assert np.allclose(fused.positions[order[0]], [0.0, 0.2, 2.0], atol=1e-6)   # mean of y = 0, 0.3, 0.3
    assert np.allclose(fused.positions[order[2]], [9.0, 0.0, 2.0])               # copied, never seen again
    assert torch.allclose(fused.f_geo[order[0]], a.cloud.f_geo[0] + 1.0, atol=1e-6)


@pytest.fixture(scope='module')
def mapped_session():
    """Six frames of a generated room mapped with their true poses (160x120, small budgets)."""
    spec = SequenceSpec(width=160, height=120)
    intr = spec.intrinsics()
    rend = RoomRenderer(build_room(0, n_boxes=6, n_cylinders=3), intr)
    P = loop_trajectory(300, outward_deg=35.0)
    cfg = load_preset('cpu', {'mapping_first_iters': 60, 'mapping_iters': 10, 'map_every': 2, 'mesh_every': 2,
                              'quality_every': 2, 'refine_iters': 80, 'mesh_voxel_m': 0.02})
    s = MappingSession(cfg)
    schedule = MappingSchedule(cfg.mapping.every, cfg.mapping.keyframe_every)
    for k in range(6):
        rgb, depth, _ = rend.render(P[2 * k])
        s.add_frame(k, rgb, depth, intr, P[2 * k], schedule.step(k, k in (0, 3)))
    return s


def test_refinement_optimises_features_only(mapped_session):
    """Features move, the decoders do not (the PSNR gain is guarded on the bundled bag, where it is measured:
    on this 6-frame scene the few keyframes' ray pool overfits and PSNR drops slightly)."""
    s = mapped_session
    fused, _ = fuse_submaps(s.submaps.submaps)
    views = [(f, s.map_pose(f)) for f in s.stored]
    decoder = [p.detach().clone() for p in s.decoders.parameters()]
    f_geo, f_col = fused.f_geo.clone(), fused.f_col.clone()
    loss = refine(fused, s.decoders, s.cfg, views, 20, np.random.default_rng(0))
    assert np.isfinite(loss)
    assert all(torch.equal(a, b) for a, b in zip(decoder, s.decoders.parameters()))
    assert not torch.equal(f_geo, fused.f_geo) and not torch.equal(f_col, fused.f_col)


def test_finalize_meshes_the_renders_and_the_saved_model_renders_the_same(tmp_path, mapped_session):
    s = mapped_session
    mesh, stats, renders, views = s.finalize()
    assert stats['points_after_fusion'] < stats['points_before_fusion']
    assert len(mesh.vertices) > 1000 and stats['views'] == 3 and mesh.has_vertex_colors()
    # quality views: frame 1 was never mapped (held back; 3 starts a submap, 5 follows it), 0, 2 and 4 were
    assert [f.index for f, _ in views] == [1, 0, 2, 4] and [f.held_back for f, _ in views] == [True, False, False, False]
    assert stats['held_back_views'] == 1 and stats['mapped_views'] == 3
    assert stats['psnr_db_mapped'] > 10 and stats['psnr_db'] > 10 and stats['render_depth_l1_m'] < 0.05
    # the mesh lies on the rendered surface: no half-voxel offset (depth of its vertices seen from view 0)
    f, T = views[0]
    pc = (np.asarray(mesh.vertices) - T[:3, 3]) @ T[:3, :3]
    u = np.round(f.intrinsics.fx * pc[:, 0] / pc[:, 2] + f.intrinsics.cx).astype(int)
    v = np.round(f.intrinsics.fy * pc[:, 1] / pc[:, 2] + f.intrinsics.cy).astype(int)
    ok = (pc[:, 2] > 0) & (u >= 0) & (u < f.intrinsics.width) & (v >= 0) & (v < f.intrinsics.height)
    d = renders[0][0][v[ok], u[ok]]
    front = np.abs(pc[ok, 2] - d) < 0.05
    assert front.mean() > 0.5 and abs(np.median(pc[ok, 2][front] - d[front])) < 0.005
    # round trip through the saved files: plain typed arrays in, the same renders out
    s.save(tmp_path)
    state = load_file(str(tmp_path / 'model.safetensors'))
    cloud = NeuralPointCloud.from_state(state)
    dec = Decoders(s.cfg.points.feature_dim, color_hidden=s.cfg.points.color_hidden).load(tmp_path / 'decoders.safetensors')
    again = render_views(cloud, dec, s.cfg, views[:1])[0]
    first = render_views(s.final, s.decoders, s.cfg, views[:1])[0]
    assert np.array_equal(again[1], first[1]) and np.allclose(again[0], first[0])


def test_mesh_from_renders_of_a_flat_wall_sits_on_it():
    from loopy_msgs_py.camera_model import Intrinsics
    intr = Intrinsics(64, 48, 40.0, 40.0, 31.5, 23.5)
    depth = np.full((48, 64), 2.0, np.float32)
    views = [(StoredFrame(k, np.zeros((48, 64, 3), np.uint8), depth, intr, 0, np.eye(4)), np.eye(4)) for k in range(3)]
    renders = [(depth, np.full((48, 64, 3), 200, np.uint8), np.ones((48, 64), bool))] * 3
    z = np.asarray(mesh_from_depth(renders, views, 0.02).vertices)[:, 2]
    assert len(z) > 100 and abs(np.median(z) - 2.0) < 1e-3


def test_depth_dropouts_render_at_the_surface_around_them(mapped_session):
    """A pixel without observed depth centres its band on its nearest observed pixel, so scattered dropouts
    (a Kinect's) render the surface around them; centred on the frame's median depth they rendered black."""
    s = mapped_session
    if s.final is None:
        s.finalize()
    f, T = next((f, s.map_pose(f)) for f in s.stored if not f.held_back)
    full = render_views(s.final, s.decoders, s.cfg, [(f, T)])[0]
    holes = np.zeros(f.depth.shape, bool)
    holes[::7, ::5] = True                                    # 3 % of the pixels, scattered
    holes &= full[2]
    dropped = StoredFrame(f.index, f.rgb, np.where(holes, 0.0, f.depth).astype(np.float32), f.intrinsics,
                          f.submap_id, f.T_local)
    depth, color, valid = render_views(s.final, s.decoders, s.cfg, [(dropped, T)])[0]
    assert holes.sum() > 100 and valid[holes].mean() > 0.97
    assert np.median(np.abs(depth[holes] - full[0][holes])) < 0.01
    diff = np.abs(color[holes].astype(int) - full[1][holes].astype(int)).mean()
    assert diff < 8, diff
