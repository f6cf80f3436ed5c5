"""Bag write/read round trips (rosbags storage, rclpy CDR) and the loopy-bag command."""
import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from conftest import run_exe
from loopy_msgs_py import topics
from loopy_msgs_py.bags.bag_io import BagWriter, bag_topics, iter_bag, read_bag_frames, read_ground_truth
from loopy_msgs_py.datasets import open_dataset


@pytest.mark.parametrize('storage,encoding,compressed', [
    ('mcap', '16UC1', False), ('mcap', '32FC1', False), ('sqlite3', '16UC1', False), ('mcap', '16UC1', True)])
def test_dataset_bag_round_trip(tmp_path, small_sequence, storage, encoding, compressed):
    from loopy_msgs_py.bags.bag_io import write_dataset_bag
    ds = open_dataset(small_sequence)
    out = write_dataset_bag(ds, tmp_path / 'b', storage, encoding, compressed, color_format='png')
    t = bag_topics(out)
    image_topics = ([topics.COLOR_IMAGE + '/compressed', topics.DEPTH_IMAGE + '/compressedDepth'] if compressed
                    else [topics.COLOR_IMAGE, topics.DEPTH_IMAGE])
    assert sorted(t) == sorted(image_topics + [topics.COLOR_INFO, topics.GROUND_TRUTH_POSE])
    assert all(n == len(ds) for _, n in t.values())
    frames, intr = read_bag_frames(out)
    assert intr == ds.intrinsics and len(frames) == len(ds)
    for f, g in zip(frames, ds):
        assert f.stamp == pytest.approx(g.stamp, abs=1e-6)
        np.testing.assert_array_equal(f.rgb, g.rgb)                 # png / raw colour: lossless
        tol = 1e-6 if encoding == '32FC1' else 5e-4                 # 16UC1 stores millimetres
        np.testing.assert_allclose(f.depth, g.depth, atol=tol)
        assert ((f.depth == 0) == (g.depth == 0)).all()
        np.testing.assert_allclose(f.gt_pose, g.gt_pose, atol=1e-9)
    s, p = read_ground_truth(out)
    assert len(s) == len(ds)


def test_single_file_mcap_is_read_by_rosbags_and_mcap(tmp_path, small_sequence):
    from mcap_ros2.reader import read_ros2_messages

    from loopy_msgs_py.bags.bag_io import write_dataset_bag
    out = write_dataset_bag(open_dataset(small_sequence), tmp_path / 'one.mcap')
    assert out.is_file() and not list(tmp_path.glob('.bag-*'))
    with AnyReader([out]) as reader:
        assert {c.topic for c in reader.connections} >= {topics.COLOR_IMAGE, topics.GROUND_TRUTH_POSE}
        conn = [c for c in reader.connections if c.topic == topics.DEPTH_IMAGE][0]
        _, _, raw = next(reader.messages(connections=[conn]))
        msg = reader.deserialize(raw, conn.msgtype)
        assert msg.encoding == '16UC1' and msg.width == 160
    n = sum(1 for m in read_ros2_messages(str(out), topics=[topics.GROUND_TRUTH_POSE]))
    assert n == 24


def test_writer_refuses_to_overwrite(tmp_path):
    (tmp_path / 'x.mcap').write_bytes(b'')
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / 'x.mcap')


def test_loopy_bag_cli_convert_info_export(tmp_path, small_sequence):
    run_exe('loopy-bag', 'convert', str(small_sequence), str(tmp_path / 'bag'), '--compressed', '--color-format', 'png',
            '--max-frames', '10')
    assert (tmp_path / 'bag' / 'gt_mesh.ply').exists()
    info = run_exe('loopy-bag', 'info', str(tmp_path / 'bag')).stdout
    assert '/camera/color/image_raw/compressed' in info and 'sensor_msgs/msg/CompressedImage' in info
    run_exe('loopy-bag', 'export', str(tmp_path / 'bag'), str(tmp_path / 'tum'))
    back = open_dataset(tmp_path / 'tum')
    orig = open_dataset(small_sequence)
    assert len(back) == 10 and back.intrinsics == orig.intrinsics
    np.testing.assert_array_equal(back[3].rgb, orig[3].rgb)            # png: lossless
    np.testing.assert_allclose(back[3].depth, orig[3].depth, atol=6e-4)
    bad = run_exe('loopy-bag', 'convert', str(tmp_path / 'nothing'), str(tmp_path / 'b2'), check=False)
    assert bad.returncode != 0 and 'not a TUM' in bad.stderr


def test_bundled_bag_contents():
    from conftest import BUNDLED_BAG
    t = bag_topics(BUNDLED_BAG)
    assert t[topics.COLOR_IMAGE + '/compressed'][1] == 300 and t[topics.GROUND_TRUTH_POSE][1] == 300
    size = sum(p.stat().st_size for p in BUNDLED_BAG.iterdir())
    assert size < 24e6
    first = next(iter_bag(BUNDLED_BAG, {topics.COLOR_INFO})).decode()
    assert (first.width, first.height) == (320, 240)
    assert (BUNDLED_BAG / 'gt_mesh.ply').exists()


def test_real_bag_contents():
    """The shipped real slice: 300 frames under issue 10's 25 MB, with the Kinect's distortion in camera_info
    (the graph undistorts from it) and the ground truth for scoring."""
    from conftest import REAL_BAG as bag
    t = bag_topics(bag)
    for topic in (topics.COLOR_IMAGE + '/compressed', topics.DEPTH_IMAGE + '/compressedDepth', topics.COLOR_INFO,
                  topics.GROUND_TRUTH_POSE):
        assert t[topic][1] == 300, topic
    assert sum(p.stat().st_size for p in bag.iterdir()) < 25e6
    info = next(iter_bag(bag, {topics.COLOR_INFO})).decode()
    assert (info.width, info.height) == (320, 240) and info.distortion_model == 'plumb_bob'
    assert np.allclose(info.d, [0.2624, -0.9531, -0.0054, 0.0026, 1.1633])
