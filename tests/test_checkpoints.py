"""The tracker's and mapper's checkpoints (ROS-free): a session restored from one goes on as the killed one
would have."""
import json

import numpy as np
import open3d.core as o3c
import pytest

from conftest import BUNDLED_BAG
from loopy_mapper.checkpoint import MapperCheckpoint
from loopy_mapper.mapping_session import MappingSession
from loopy_msgs_py.mapping_schedule import FrameSchedule
from loopy_msgs_py.slam_config import load_preset
from loopy_tracker.checkpoint import TrackerCheckpoint
from loopy_tracker.session import TrackingSession


@pytest.fixture(scope='module')
def frames():
    from loopy_msgs_py.bags.bag_io import read_bag_frames, read_ground_truth
    fr, _ = read_bag_frames(BUNDLED_BAG)
    _, gt = read_ground_truth(BUNDLED_BAG)
    return list(fr)[:12], gt[:12]


def active_weight(voxel_grid) -> float:
    """The summed integration weight of a TSDF's allocated blocks."""
    active = voxel_grid.hashmap().active_buf_indices().to(o3c.int64)
    return float(voxel_grid.attribute('weight')[active].sum().item())


def test_a_tracker_restored_from_its_checkpoint_tracks_on_as_the_killed_one(frames, tmp_path):
    """Killed after frame 6: the restored session has the same frames, submap and schedule, and its motion prior
    (odometry to the last frame, the model TSDF rebuilt from the kept frames) gives the same next poses."""
    fr, _ = frames
    cfg = load_preset('cpu')
    ckpt = TrackerCheckpoint(tmp_path / 'ckpt', keep=50)
    a = TrackingSession(cfg)
    for f in fr[:7]:
        tf = a.track(f.rgb, f.depth, f.intrinsics, int(f.stamp * 1e9))
        ckpt.append(tf, f.rgb, f.depth, f.intrinsics)
    with open(ckpt.root / 'frames.jsonl', 'a') as fh:
        fh.write('{"index": 7, "stamp_ns"')                     # the kill tore the next line
    b = TrackingSession(cfg)
    kept, recent = TrackerCheckpoint(ckpt.root, keep=50).load()
    b.resume(kept, recent)
    assert [f.stamp_ns for f in b.frames] == [f.stamp_ns for f in a.frames] and len(recent) == 7
    assert b.submap_id == a.submap_id and np.allclose(b.keyframe_local, a.keyframe_local)
    # the model TSDF holds the same frames at the same poses (integration is per voxel, so it repeats exactly)
    ma, mb = a.prior._model, b.prior._model
    assert mb.model.frames == ma.model.frames == 6 and mb.pending and np.allclose(mb.anchor, ma.anchor)
    assert mb.model.grid.hashmap().size() == ma.model.grid.hashmap().size()
    assert active_weight(mb.model.grid) == active_weight(ma.model.grid) > 0
    for f in fr[7:]:
        ta = a.track(f.rgb, f.depth, f.intrinsics, int(f.stamp * 1e9))
        tb = b.track(f.rgb, f.depth, f.intrinsics, int(f.stamp * 1e9))
        assert ta.schedule == tb.schedule and ta.submap_id == tb.submap_id
        # Open3D's parallel sums (2 threads) make the poses differ from run to run by up to 1.6 mm here
        assert np.linalg.norm(ta.T_local[:3, 3] - tb.T_local[:3, 3]) < 5e-3, f.stamp
    # only the newest `keep` frames keep their images
    small = TrackerCheckpoint(tmp_path / 'small', keep=2)
    for tf, f in zip(a.frames[:5], fr):
        small.append(tf, f.rgb, f.depth, f.intrinsics)
    assert sorted(p.name for p in small.root.glob('recent_*.npz')) == ['recent_00003.npz', 'recent_00004.npz']


def test_a_restored_tracker_keeps_every_relocalization_keyframe(frames, tmp_path):
    """The keyframes of frames long gone from the kept images survive a restart, the database's thinning
    reaches the disk, a keyframe file torn by the kill is skipped, and the restored keyframes relocalize."""
    fr, _ = frames
    cfg = load_preset('cpu')
    ckpt = TrackerCheckpoint(tmp_path / 'ckpt', keep=2)
    a = TrackingSession(cfg)
    for f in fr:
        ckpt.append(a.track(f.rgb, f.depth, f.intrinsics, int(f.stamp * 1e9)), f.rgb, f.depth, f.intrinsics)
        ckpt.sync_keyframes(a.keyframes.keyframes)
    assert [kf.index for kf in a.keyframes.keyframes] == [0, 5, 10]
    a.keyframes.keyframes = a.keyframes.keyframes[::2]                  # as the database thins when full
    ckpt.sync_keyframes(a.keyframes.keyframes)
    (ckpt.root / 'keyframe_00011.npz').write_bytes(b'PK\x03\x04torn')
    restored = TrackerCheckpoint(ckpt.root, keep=2)
    kept, recent = restored.load()
    b = TrackingSession(cfg)
    b.resume(kept, recent, restored.load_keyframes())
    assert len(recent) == 2 and [kf.index for kf in b.keyframes.keyframes] == [0, 10]
    for ka, kb in zip(a.keyframes.keyframes, b.keyframes.keyframes):
        assert ka.chain == kb.chain and np.array_equal(ka.descriptors, kb.descriptors)
        assert np.array_equal(ka.depth_mm, kb.depth_mm) and np.allclose(ka.points, kb.points)
    r = b.keyframes.query(fr[1].rgb, fr[1].depth, fr[1].intrinsics)
    assert r is not None and r.index == 0
    ckpt.clear()                                                        # a graph reset: the new session's
    ckpt.sync_keyframes(b.keyframes.keyframes[:1])                      # keyframe 0 is written again
    assert [kf.index for kf in TrackerCheckpoint(ckpt.root, keep=2).load_keyframes()] == [0]


def test_a_mapper_restored_from_its_checkpoint_holds_the_same_map_and_maps_on(frames, tmp_path):
    """Two submaps (the second starts at frame 6), checkpointed after each mapping step: the restored session
    has the same points and features, correction, kept frames, local keyframes and counters, and maps on."""
    fr, gt = frames
    cfg = load_preset('cpu', {'mapping_iters': 3, 'mapping_first_iters': 5, 'mesh_every': 2})
    a = MappingSession(cfg)
    ckpt = MapperCheckpoint(tmp_path / 'ckpt')
    for k, f in enumerate(fr[:11]):
        stamp = int(f.stamp * 1e9)
        sched = FrameSchedule(k, k in (0, 6), k % 2 == 0 or k == 6, k in (0, 2, 6, 8))
        if a.add_frame(stamp, f.rgb, f.depth, f.intrinsics, gt[k], sched, 1 if k >= 6 else 0) is not None:
            ckpt.write(a, stamp)
            last = stamp
    a.submaps.submaps[0].correction[:3, 3] = [0.1, 0, 0]         # a correction after the last write is not kept
    assert not list(ckpt.root.glob('keyframe_0000[0-2].npz'))     # submap 0's keyframes went with it
    b = MappingSession(cfg)
    assert MapperCheckpoint(ckpt.root).restore(b) == (2, last)
    for sa, sb in zip(a.submaps.submaps, b.submaps.submaps):
        for key, va in sa.cloud.state().items():
            np.testing.assert_array_equal(va, sb.cloud.state()[key])
        assert sa.keyframe_index == sb.keyframe_index and np.allclose(sa.keyframe_T_wc, sb.keyframe_T_wc)
    assert np.allclose(b.submaps.submaps[0].correction, np.eye(4))
    assert [kf.index for kf in b.submaps.active.mapper.keyframes] == [6, 8]
    assert [f.index for f in b.stored] == [f.index for f in a.stored]
    assert (b.frames, b.mapped, b.keyframe_indices) == (a.frames, a.mapped, a.keyframe_indices)
    meta = json.loads((ckpt.root / 'session.json').read_text())
    assert meta['stamp_ns'] == last
    before = len(b.submaps.active.cloud)
    f = fr[11]
    info = b.add_frame(int(f.stamp * 1e9), f.rgb, f.depth, f.intrinsics, gt[11], FrameSchedule(11, False, True, False), 1)
    assert info is not None and info['window'] == 3 and len(b.submaps.active.cloud) >= before
