"""Tracking loss and relocalization (ROS-free): the keyframe database and the tracking session on the bundled
bag with frames cut out, as a kidnapped or covered camera gives them."""
import numpy as np
import pytest

from conftest import BUNDLED_BAG
from loopy_msgs_py.slam_config import load_preset
from loopy_tracker.relocalization import KeyframeDatabase
from loopy_tracker.session import TrackingSession
from test_dds_processes import rclpy_node  # noqa: F401  (a fixture)


@pytest.fixture(scope='module')
def bag():
    from loopy_msgs_py.bags.bag_io import read_bag_frames, read_ground_truth
    fr, _ = read_bag_frames(BUNDLED_BAG)
    _, gt = read_ground_truth(BUNDLED_BAG)
    return list(fr), gt


def relative_error_m(T_a, T_b, G_a, G_b) -> float:
    """Translation error of the estimated motion a -> b against the true one."""
    return float(np.linalg.norm((np.linalg.inv(T_a) @ T_b)[:3, 3] - (np.linalg.inv(G_a) @ G_b)[:3, 3]))


def test_keyframes_relocalize_a_frame_that_sees_a_mapped_place_and_refuse_one_that_does_not(bag):
    """The bag's last frames look where its first did (measured: 37 to 48 PnP inliers against frame 0, 3 to 10
    cm); frame 180 sees nothing of frames 0 to 119 (at most 8 matches survive)."""
    fr, gt = bag
    db = KeyframeDatabase(min_inliers=30)
    for k in range(0, 120, 10):
        db.add(k, fr[k].rgb, fr[k].depth, fr[k].intrinsics)
    r = db.query(fr[299].rgb, fr[299].depth, fr[299].intrinsics)
    assert r is not None and r.index <= 20 and r.inliers >= 30
    assert relative_error_m(np.eye(4), r.T_kf_cur, gt[r.index], gt[299]) < 0.08
    assert db.query(fr[180].rgb, fr[180].depth, fr[180].intrinsics) is None
    blank = np.zeros_like(fr[180].rgb)
    assert db.query(blank, fr[180].depth, fr[180].intrinsics) is None


def test_the_keyframe_database_thins_out_instead_of_growing(bag, monkeypatch):
    """Beyond MAX_KEYFRAMES every other keyframe is dropped (memory and matching time stay bounded), and the
    ones kept still relocalize."""
    from loopy_tracker import relocalization
    monkeypatch.setattr(relocalization, 'MAX_KEYFRAMES', 4)
    fr, _ = bag
    db = KeyframeDatabase(min_inliers=30)
    for k in range(0, 25, 5):
        db.add(k, fr[k].rgb, fr[k].depth, fr[k].intrinsics)
    assert [kf.index for kf in db.keyframes] == [0, 10, 20]
    assert db.query(fr[1].rgb, fr[1].depth, fr[1].intrinsics).index == 0


def run(fr, indices, cfg=None):
    s = TrackingSession(cfg or load_preset('cpu'))
    out = [(k, s.track(fr[k].rgb, fr[k].depth, fr[k].intrinsics, int(fr[k].stamp * 1e9))) for k in indices]
    return s, out


def test_a_camera_back_at_a_mapped_place_is_relocalized_into_the_same_map(bag):
    """Frames 0-15, then (the lens covered meanwhile) 285-299: the first frames after the gap have no odometry
    to the last one and are lost until one is relocalized (measured: 3 lost, then 68 inliers against frame 0);
    it resumes at the true pose relative to the start within the refined registration's and the model's
    accuracy, and tracking goes on from it (the odometry itself is 4.3 cm off at frame 15). The relocalized
    frame starts a submap chain (its motion from the frame before the loss is unknown) and carries a place
    link into frame 0's submap for the loop closer."""
    fr, gt = bag
    s, out = run(fr, [*range(16), *range(285, 300)])
    after = [(k, f) for k, f in out if k >= 285]
    status = [f.status for _, f in after]
    assert 'relocalized' in status and 'new_chain' not in status, status
    first = status.index('relocalized')
    assert first <= 3 and all(x == 'tracking' for x in status[first + 1:]), status
    assert s.stats()['frames_lost'] == first and s.stats()['relocalizations'] == 1
    T0 = s.frames[0].T_local
    errors = [relative_error_m(T0, f.T_local, gt[0], gt[k]) for k, f in after[first:]]
    assert errors[0] < 0.08 and max(errors[1:]) < 0.07, errors
    assert len(s.frames) == 16 + len(after) - first          # a lost frame has no pose
    reloc = after[first][1]
    assert reloc.chain_start and reloc.new_submap and reloc.link is not None
    assert reloc.link.submap_id == s.frames[0].submap_id
    assert reloc.link.keyframe == 0 and relative_error_m(T0, reloc.link.T_submap_cam, gt[0], gt[after[first][0]]) < 0.01


def test_a_new_chain_links_itself_to_the_earlier_chain_where_the_camera_sees_it_again(bag):
    """Frames 0-10, then 270-299 (kidnapped to a place frames 0-10 do not show): after 5 lost frames a new
    chain starts at 275; from about frame 289 the camera sees frame 0's place again, and the tracker links the
    chain's submaps to it (one link per submap, every 5th frame tried): PnP against the keyframes, refined by
    the RGB-D odometry against the keyframe (measured 0.3 and 0.6 mm off; PnP alone 5 to 19 cm). The link is
    where the keyframe's tracked pose and that registration put the camera, so it is judged against them."""
    fr, gt = bag
    cfg = load_preset('cpu')
    cfg.tracking.new_chain_after = 5
    s, out = run(fr, [*range(11), *range(270, 300)], cfg)
    assert [f.status for k, f in out if k >= 270][:6] == ['lost'] * 5 + ['new_chain']
    assert not any(f.link for k, f in out if k < 270)        # the first chain has the loop closer's BoW
    links = [(k, f) for k, f in out if f.link is not None]
    assert len(links) >= 1 and s.stats()['place_links'] == len(links)
    assert len({f.submap_id for _, f in links}) == len(links)                 # one per submap
    index = {id(f): k for k, f in out}
    for k, f in links:
        kf = s.frames[f.link.keyframe]
        assert k >= 280 and f.link.submap_id == kf.submap_id == s.frames[0].submap_id
        assert relative_error_m(kf.T_local, f.link.T_submap_cam, gt[index[id(kf)]], gt[k]) < 0.005, k


def test_a_kidnapped_camera_starts_a_new_chain_after_the_configured_frames(bag):
    """Frames 0-15, then 180 on (a place not mapped before): lost until ``new_chain_after`` frames with depth
    failed to relocalize, then a new submap that is flagged as not linked to the one before."""
    fr, _ = bag
    cfg = load_preset('cpu')
    cfg.tracking.new_chain_after = 5
    s, out = run(fr, [*range(16), *range(180, 195)], cfg)
    status = [f.status for k, f in out if k >= 180]
    assert status[:5] == ['lost'] * 5 and status[5] == 'new_chain', status
    start = next(f for _, f in out if f.status == 'new_chain')
    assert start.chain_start and start.new_submap and start.submap_id == s.frames[15].submap_id + 1
    assert not any(f.chain_start for f in s.frames if f is not start)
    assert all(x == 'tracking' for x in status[6:]), status
    st = s.stats()
    assert (st['frames_lost'], st['submap_chains'], st['relocalizations']) == (5, 2, 0)


def test_tracker_node_reports_the_loss_and_relocalizes_on_real_dds(bag, tmp_path, ros_env, rclpy_node):  # noqa: F811
    """The same covered-camera frames through a tracker_node process: each frame's state on
    /loopy/tracking_status, one error for the loss, no pose for a lost frame, every other one tracked, the
    loss counted in tracking_stats.json. /loopy/odometry stays continuous (REP-105) through the relocalization:
    the relocalized frame's base is where the last frame before the loss left it, while /loopy/pose jumps
    (the camera moved about 45 cm meanwhile)."""
    import json
    import time

    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Odometry

    from loopy_msgs_py import topics
    from loopy_msgs_py.conversions.camera_info import intrinsics_to_camera_info
    from loopy_msgs_py.conversions.image import depth_to_image, numpy_to_image
    from loopy_msgs_py.conversions.pose import pose_to_matrix
    from loopy_msgs_py.evaluation.trajectory_metrics import read_tum_trajectory
    from test_node_input import TrackerUnderTest, stamp_of
    fr, _ = bag
    tr = TrackerUnderTest(rclpy_node, tmp_path, ros_env)
    states = []
    rclpy_node.create_subscription(DiagnosticArray, topics.TRACKING_STATUS,
                                   lambda m: states.append(m.status[0].message), 50)
    odometry = []
    rclpy_node.create_subscription(Odometry, topics.ODOMETRY,
                                   lambda m: odometry.append(pose_to_matrix(m.pose.pose)), 50)
    tr.info.publish(intrinsics_to_camera_info(fr[0].intrinsics))
    time.sleep(0.5)
    seq = [*range(16), *range(285, 300)]
    for n, k in enumerate(seq):
        tr.send(numpy_to_image(fr[k].rgb, 'rgb8'), depth_to_image(fr[k].depth, '16UC1'), stamp_of(n))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(states) < len(seq):
        time.sleep(0.2)
    lost = states.count('lost')
    log = tr.wait_for_poses(len(seq) - lost)
    assert len(states) == len(seq) and lost >= 1 and states.count('relocalized') == 1, states
    assert states[:16] == ['tracking'] * 16 and states.index('relocalized') == 16 + lost, states
    assert len(tr.poses) == len(seq) - lost, log
    assert log.count('tracking lost at frame') == 1 and 'relocalized against frame' in log, log
    stats = json.loads((tmp_path / 'tracker' / 'tracking_stats.json').read_text())
    assert (stats['frames_lost'], stats['relocalizations']) == (lost, 1), stats
    assert len(read_tum_trajectory(tmp_path / 'tracker' / 'trajectory.txt')[0]) == len(seq) - lost
    assert len(odometry) == len(tr.poses)
    steps = [np.linalg.norm(b[:3, 3] - a[:3, 3]) for a, b in zip(odometry, odometry[1:])]
    jumps = [np.linalg.norm(b[:3, 3] - a[:3, 3]) for a, b in zip(tr.matrices, tr.matrices[1:])]
    assert steps[15] < 1e-6 and jumps[15] > 0.3, (steps[15], jumps[15])
    assert max(steps) < 0.05, steps


def test_odometry_started_from_the_last_velocity_keeps_a_live_tracker_that_drops_frames_on_track(bag):
    """Every 5th frame of the bundled bag (a live tracker that keeps up with one frame in five): the camera turns
    9 degrees and moves 16 cm between frames 35 and 40, beyond the frame-to-frame odometry from no motion
    (it fails and tracking is lost), within its reach from the last motion scaled to the time gap
    (measured over the whole bag: 0 lost frames and 13.6 cm ATE, against 30 lost and 3 chains)."""
    fr, gt = bag
    lost = {}
    for velocity in (False, True):
        cfg = load_preset('cpu')
        cfg.tracking.velocity_after_drops = velocity
        s = TrackingSession(cfg)
        out = [(k, s.track(fr[k].rgb, fr[k].depth, fr[k].intrinsics, int(fr[k].stamp * 1e9), after_drops=k > 0))
               for k in range(0, 76, 5)]
        lost[velocity] = s.stats()['frames_lost']
        if velocity:
            errors = [relative_error_m(s.frames[0].T_local, f.T_local, gt[0], gt[k]) for k, f in out]
            assert max(errors) < 0.2, errors          # measured 13.5 cm at frame 75: wider steps drift more
    assert lost[False] >= 1 and lost[True] == 0, lost
