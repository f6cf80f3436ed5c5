"""Loop closure's ROS-free parts: vocabulary, place recognition, registration, prefilter, robust PGO."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from loopy_loop_closer.place_recognition import PlaceRecognizer, orb_descriptors
from loopy_loop_closer.pose_graph import SubmapPoseGraph
from loopy_loop_closer.registration import Constraint, Surface, prefilter, register
from loopy_loop_closer.submap_surface import SubmapSurface
from loopy_loop_closer.vocabulary import DEFAULT_VOCABULARY, Vocabulary
from loopy_msgs_py.slam_config import RegistrationConfig
from loopy_msgs_py.synthetic.generate import SequenceSpec
from loopy_msgs_py.synthetic.renderer import RoomRenderer
from loopy_msgs_py.synthetic.room import build_room
from loopy_msgs_py.synthetic.trajectory import loop_trajectory


def pose(t=(0, 0, 0), rotvec_deg=(0, 0, 0)):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(rotvec_deg)).as_matrix()
    T[:3, 3] = t
    return T


@pytest.fixture(scope='module')
def room():
    """A generated room the shipped vocabulary was not trained on (its seeds are 201-204)."""
    spec = SequenceSpec()
    return RoomRenderer(build_room(7), spec.intrinsics()), loop_trajectory(300, seed=7), spec.intrinsics()


def test_bow_ranks_the_true_revisit_first(room):
    rend, P, _ = room
    places = PlaceRecognizer(Vocabulary.load(), top_k=4, min_gap=2)
    for sid, k in enumerate((0, 60, 120, 180, 240)):
        places.add_keyframe(sid, rend.render(P[k])[0])
    revisit = rend.render(P[0] @ pose((0.05, 0.0, -0.08), (0, 4, 0)))[0]      # back near the start
    places.add_keyframe(9, revisit)
    places.entries[9].s_min = 0.0
    ranked = places.query(9)
    assert [c.match for c in ranked][0] == 0
    assert ranked[0].score > 1.3 * ranked[1].score
    # s_min: a candidate must beat the lowest score between the keyframe and its own submap's frames
    places.entries[9].s_min = 1.0
    assert places.query(9) == []
    places.entries[9].s_min = 0.0
    places.min_gap = 10
    assert all(9 - c.match >= 10 for c in places.query(9))


def test_vocabulary_train_lookup_and_dbow2_text_round_trip(tmp_path, room):
    rend, P, _ = room
    per_image = [orb_descriptors(rend.render(P[k])[0]) for k in (0, 50, 100, 150)]
    voc = Vocabulary.train(per_image, k=4, depth=3, seed=1)
    assert 4 < voc.words <= 64
    v = voc.transform(per_image[0])
    assert abs(sum(v.values()) - 1) < 1e-9 and Vocabulary.score(v, v) == pytest.approx(1.0)
    assert Vocabulary.score(v, voc.transform(per_image[2])) < 0.9
    voc.save_dbow2_text(tmp_path / 'voc.txt')
    back = Vocabulary.load(tmp_path / 'voc.txt')
    assert np.array_equal(back.lookup(per_image[1]), voc.lookup(per_image[1]))
    assert np.allclose(back.weights, voc.weights, atol=1e-6)
    (tmp_path / 'bad.txt').write_text('10 6 0 0\n0 1 1 2 3\n')
    with pytest.raises(ValueError, match='expected'):
        Vocabulary.load(tmp_path / 'bad.txt')


def surface(rend, intr, poses, offset=np.eye(4)):
    s = SubmapSurface()
    for T in poses:
        _, depth, _ = rend.render(T)
        s.integrate(depth, intr, offset @ T)
    return s.point_cloud()


@pytest.mark.parametrize('icp_voxel', [0.0, 0.02])      # every surface vertex (the paper), after an opt-in 2 cm stage
def test_registration_recovers_a_known_drift_between_two_submap_surfaces(room, icp_voxel):
    rend, P, intr = room
    drift = pose((0.12, -0.04, 0.08), (1.0, 4.0, -2.0))
    src = surface(rend, intr, P[0:12:4])                 # submap s in the true frame
    tgt = surface(rend, intr, P[4:16:4], drift)          # submap t mapped in a drifted frame
    assert len(src.points) > 5000
    cfg = RegistrationConfig(icp_voxel=icp_voxel)
    s = Surface.of(src, cfg.voxel, icp_voxel)
    assert len(s.cloud.points) == len(src.points)        # the final ICP and the information use every vertex
    if icp_voxel:
        assert len(s.coarse.points) < len(src.points) / 2
        assert np.allclose(np.linalg.norm(np.asarray(s.coarse.normals), axis=1), 1.0)
    else:
        assert s.coarse is None
    c = register(src, tgt, 5, 0, cfg)
    assert c is not None and c.fitness > 0.3
    err = np.linalg.inv(drift) @ c.transformation
    assert np.linalg.norm(err[:3, 3]) < 0.02
    assert np.degrees(Rotation.from_matrix(err[:3, :3]).magnitude()) < 1.0
    assert np.all(np.linalg.eigvalsh(c.information) > 0)
    assert register(src, surface(rend, intr, []), 5, 1) is None          # nothing to register against


def test_a_loop_whose_ransac_rotation_disagrees_with_the_estimate_skips_icp(room):
    """The plausibility rule (deviation 24) is applied to RANSAC's result before ICP, its costly part: with
    corrections that predict a 60 deg turn between the submaps, the registration is counted implausible
    and no edge comes back; with corrections that agree, the same pair gives its edge."""
    from loopy_loop_closer.session import LoopCloserSession, SubmapRecord
    from loopy_msgs_py.slam_config import LoopClosureConfig
    rend, P, intr = room
    session = LoopCloserSession(LoopClosureConfig(), Vocabulary.load(DEFAULT_VOCABULARY))
    drift = pose((0.12, -0.04, 0.08), (1.0, 4.0, -2.0))
    for sid, cloud in ((5, surface(rend, intr, P[0:12:4])), (0, surface(rend, intr, P[4:16:4], drift))):
        session.submaps[sid] = SubmapRecord(sid, np.eye(4), None, cloud)
    session.corrections = {5: pose((0, 0, 0), (0.0, 0.0, 60.0))}
    kind, c, _ = session._register(5, 0, 'loop')
    assert kind == 'implausible' and c is None
    session.corrections = {}
    kind, c, _ = session._register(5, 0, 'loop')
    assert kind == 'loop' and np.linalg.norm((np.linalg.inv(drift) @ c.transformation)[:3, 3]) < 0.02
    session.pending.append(session.pool.submit(lambda: ('implausible', None, 0.0)))
    session.poll(wait=True)
    assert session.stats.loops_implausible == 1 and session.stats.loops_registered == 0


def test_an_odometry_edge_is_the_identity_weighted_by_the_overlap_at_the_identity(room):
    """The paper's odometry edge (identity constraint between adjacent submaps): no registration runs, its
    information is the correspondences' at the identity, as ICP's would be for submaps in one frame; submaps that
    do not overlap give none (the pose graph then chains them weakly)."""
    from loopy_loop_closer.session import LoopCloserSession, SubmapRecord
    from loopy_msgs_py.slam_config import LoopClosureConfig
    rend, P, intr = room
    session = LoopCloserSession(LoopClosureConfig(), Vocabulary.load(DEFAULT_VOCABULARY))
    far = pose((3.0, 0.0, 0.0))
    for sid, cloud in ((1, surface(rend, intr, P[4:16:4])), (0, surface(rend, intr, P[0:12:4])),
                       (2, surface(rend, intr, P[8:20:4], far))):
        session.submaps[sid] = SubmapRecord(sid, np.eye(4), None, cloud)
    kind, c, _ = session._register(1, 0, 'odometry')
    assert kind == 'odometry' and np.array_equal(c.transformation, np.eye(4)) and c.fitness > 0.3
    cfg = RegistrationConfig()
    icp = register(session.submaps[1].cloud, session.submaps[0].cloud, 1, 0, cfg)
    assert np.linalg.norm(icp.transformation[:3, 3]) < 0.005           # ICP would have stayed at the identity
    np.testing.assert_allclose(c.information, icp.information, rtol=0.05, atol=1.0)
    assert session._register(2, 1, 'odometry')[1] is None
    assert all(rec.features is None for rec in session.submaps.values())    # no FPFH for an odometry edge


def test_a_place_link_is_refined_by_icp_from_the_trackers_pose_and_places_its_chain(room):
    """A place link (the tracker's registration of a frame of submap 5 against a keyframe of submap 0, here 5 cm
    / 2 deg off the truth) becomes a loop edge by ICP from it, without RANSAC, and is trusted alone to place submap 5's
    chain; a link that ICP cannot bring near its hint (50 cm and 25 deg off) gives no edge."""
    from loopy_loop_closer.session import LoopCloserSession, SubmapRecord
    from loopy_msgs_py.slam_config import LoopClosureConfig
    rend, P, intr = room
    session = LoopCloserSession(LoopClosureConfig(), Vocabulary.load(DEFAULT_VOCABULARY))
    drift = pose((0.12, -0.04, 0.08), (1.0, 4.0, -2.0))
    for sid, cloud in ((5, surface(rend, intr, P[0:12:4])), (0, surface(rend, intr, P[4:16:4], drift))):
        session.submaps[sid] = SubmapRecord(sid, np.eye(4), None, cloud, chain_start=sid == 5)
    hint = drift @ pose((0.03, 0.04, -0.01), (1.5, -1.0, 0.5))
    kind, c, _ = session._register(5, 0, 'link', hint)
    assert kind == 'link' and c is not None
    err = np.linalg.inv(drift) @ c.transformation
    assert np.linalg.norm(err[:3, 3]) < 0.02 and np.degrees(Rotation.from_matrix(err[:3, :3]).magnitude()) < 1.0
    _, wrong, _ = session._register(5, 0, 'link', drift @ pose((0.5, 0.0, 0.0), (0, 25, 0)))
    assert wrong is None
    session.pending.append(session.pool.submit(lambda: (kind, c, 0.0)))
    corrections = session.poll(wait=True)
    assert session.stats.links_registered == 1 and session.linked_pairs == {(5, 0)}
    assert session._chain_placement(session.graph.loops)        # one confirmed link places the chain
    np.testing.assert_allclose(corrections[5], corrections[0] @ c.transformation, atol=1e-3)      # C_s = C_t T_st


def constraint(s, t, T, fitness=0.5, weight=1000.0):
    return Constraint(s, t, T, np.eye(6) * weight, fitness, 0.01)


def test_prefilter_drops_the_outlier_translation_and_low_fitness():
    loops = [constraint(5, 0, pose((0.05, 0, 0))), constraint(6, 1, pose((0.0, 0.08, 0))),
             constraint(7, 2, pose((0.06, 0.02, 0))), constraint(8, 3, pose((1.2, 0.5, 0))),
             constraint(9, 4, pose((0.05, 0, 0)), fitness=0.02)]
    kept = prefilter(loops, sigma_min=0.15, f_min=0.1)
    assert [(c.source, c.target) for c in kept] == [(5, 0), (6, 1), (7, 2)]


def test_pgo_rejects_a_wrong_loop_edge_and_recovers_the_true_corrections():
    true = {s: pose((0.02 * s, -0.01 * s, 0.015 * s), (0, 0.8 * s, 0.3 * s)) for s in range(8)}
    g = SubmapPoseGraph(l_min=0.25, loop_lambda=5.0)
    for s in range(1, 8):     # identity odometry (a submap starts in its predecessor's frame), weak
        g.add_odometry(constraint(s - 1, s, np.eye(4), weight=1.0))
    for s in range(3, 8):     # good loops: T_st = C_t^-1 C_s
        g.add_loop(constraint(s, 0, np.linalg.inv(true[0]) @ true[s]))
    wrong = constraint(6, 2, pose((0.9, 0.4, -0.3), (0, 25, 0)))
    g.add_loop(wrong)
    r = g.optimize()
    assert (6, 2) in {(c.source, c.target) for c in r.rejected}
    assert len(r.accepted) == 5
    for s, T in true.items():
        err = np.linalg.inv(T) @ r.corrections[s]
        assert np.linalg.norm(err[:3, 3]) < 0.01, s
        assert np.degrees(Rotation.from_matrix(err[:3, :3]).magnitude()) < 0.5, s


def test_a_submap_chain_started_after_a_tracking_loss_is_joined_by_its_loop():
    """Submaps 0-1 and 2-3 are two chains (tracking lost before 2, which started where 1 ended): 2 gets no
    odometry edge, and the loops 3 -> 0 and 2 -> 1 are not judged by a rotation nothing predicts. One loop
    alone does not place a chain (from the identity it disagrees by 90 degrees and 2 m and is pruned); with a
    second that agrees, the pose graph starts chain 1 where they put it, the line process keeps both and the
    chains land in one map."""
    from loopy_loop_closer.session import LoopCloserSession, SubmapRecord
    from loopy_msgs_py.slam_config import LoopClosureConfig
    s = LoopCloserSession(LoopClosureConfig(), Vocabulary.load(str(DEFAULT_VOCABULARY)))
    for sid in range(4):
        s.submaps[sid] = SubmapRecord(sid, np.eye(4), None, chain_start=sid == 2)
    strong = np.eye(6) * 1e4
    s.graph.add_odometry(Constraint(1, 0, np.eye(4), strong, 0.9, 0.01))
    s.graph.add_odometry(Constraint(3, 2, np.eye(4), strong, 0.9, 0.01))
    D = pose((2.0, 0.5, 0.0), (0, 0, 90))                  # where chain 1's frame lies in the map
    loop = Constraint(3, 0, D, strong, 0.6, 0.01)
    assert [s.chain(k) for k in range(4)] == [0, 0, 1, 1]
    assert s.rotation_disagreement(3, 0, D) == 0.0        # no accepted loop joins the chains yet
    s.graph.add_loop(loop)
    s.optimize()
    assert not s.result.accepted and not s._chain_placement([loop])          # one loop: not placed, pruned
    wrong = Constraint(3, 1, pose((-1.0, 3.0, 0.0), (0, 0, 160)), strong, 0.7, 0.01)   # a mis-registration
    assert not s._chain_placement([loop, wrong])
    second = Constraint(2, 1, D, strong, 0.5, 0.01)
    s.graph.add_loop(second)
    corrections = s.optimize()
    assert sorted((c.source, c.target) for c in s.result.accepted) == [(2, 1), (3, 0)]
    for sid in (2, 3):
        np.testing.assert_allclose(corrections[sid], D, atol=1e-3)
    for sid in (0, 1):
        np.testing.assert_allclose(corrections[sid], np.eye(4), atol=1e-3)
    assert s.rotation_disagreement(3, 0, D) < 1e-3        # joined: judged against the estimate again
