"""KITTI -> MCAP conversion, MCAP validation and bag reading."""

import os
import shutil

import numpy as np
import pytest
from test_reliability_files import assert_error_or_exact_prefix

from integer_ros.errors import BagError, DatasetError
from integer_ros.io import bag

START = 1_650_000_000 * 10**9


@pytest.fixture
def converted(kitti_sequence, tmp_path):
    """(truth, summary) of a 6-frame fixture converted to tmp_path/bag."""
    truth = kitti_sequence(n_frames=6, n_points=1200)
    summary = bag.convert_kitti(truth, tmp_path / "bag", start_time_ns=START)
    return truth, summary


def test_convert_writes_a_valid_rosbag2(converted, tmp_path):
    truth, summary = converted
    assert (summary.bag / "metadata.yaml").is_file() and summary.mcap.is_file()
    assert summary.counts == {"/points": 6, "/gt/pose": 6} and summary.frames == 6
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".bag.")]  # no staging left
    report = bag.validate_mcap(summary.mcap)
    assert report["counts"] == {"/points": 6, "/gt/pose": 6}
    assert report["topics"] == {"/points": "sensor_msgs/msg/PointCloud2",
                                "/gt/pose": "geometry_msgs/msg/PoseStamped"}
    assert report["chunks"] >= 1 and report["chunks_with_crc"] == report["chunks"]
    assert report["data_crc"] and report["summary_crc"]
    assert bag.validate_mcap(summary.bag)["counts"] == report["counts"]  # folder works too
    topics = bag.bag_topics(summary.bag)
    assert topics["/points"] == ("sensor_msgs/msg/PointCloud2", 6)


@pytest.mark.parametrize("which", ["folder", "mcap"])
def test_read_back_scans_and_poses(converted, which):
    truth, summary = converted
    path = summary.bag if which == "folder" else summary.mcap
    scans = list(bag.iter_scans(path))
    assert len(scans) == 6
    for i, cloud in enumerate(scans):
        np.testing.assert_array_equal(cloud.points, truth.scans[i][:, :3])
        np.testing.assert_array_equal(cloud.intensity, truth.scans[i][:, 3])
        assert cloud.frame_id == "velodyne"
        assert cloud.stamp_ns == START + round(truth.times[i] * 1e9)
    stamps, T = bag.read_gt_poses(path)
    np.testing.assert_array_equal(stamps, [c.stamp_ns for c in scans])
    np.testing.assert_allclose(T, truth.T_world_velo, atol=1e-9)


def test_mcap_library_reads_the_bag(converted):
    from mcap.reader import NonSeekingReader

    _, summary = converted
    with open(summary.mcap, "rb") as f:  # the streaming reader also checks the data CRC
        topics = [c.topic for _, c, _ in NonSeekingReader(f, validate_crcs=True).iter_messages()]
    assert topics.count("/points") == 6 and topics.count("/gt/pose") == 6


def test_refuses_overwrite_and_force_replaces(converted, kitti_sequence, tmp_path):
    truth, summary = converted
    with pytest.raises(BagError, match="exists; pass force=True"):
        bag.convert_kitti(truth, summary.bag)
    again = bag.convert_kitti(truth, summary.bag, force=True, stride=2, max_frames=2,
                              points_topic="/velodyne_points")
    assert again.counts == {"/velodyne_points": 2, "/gt/pose": 2}
    assert set(bag.bag_topics(summary.bag)) == {"/velodyne_points", "/gt/pose"}
    stamps, _ = bag.read_gt_poses(summary.bag)
    np.testing.assert_array_equal(stamps, bag.DEFAULT_START_NS + np.round(truth.times[[0, 2]]
                                                                          * 1e9).astype(int))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag", "seq"]


def test_first_writes_the_tail_with_the_sequences_stamps(converted, tmp_path):
    truth, _ = converted
    tail = bag.convert_kitti(truth, tmp_path / "tail", first=4)
    assert tail.counts == {"/points": 2, "/gt/pose": 2}
    stamps, _ = bag.read_gt_poses(tail.bag)
    np.testing.assert_array_equal(stamps, bag.DEFAULT_START_NS + np.round(truth.times[[4, 5]]
                                                                          * 1e9).astype(int))
    with pytest.raises(BagError, match="first scan 6: the sequence has scans 0..5"):
        bag.convert_kitti(truth, tmp_path / "none", first=6)


def test_force_never_replaces_something_that_is_not_a_bag(kitti_sequence, tmp_path):
    truth = kitti_sequence(n_frames=2, n_points=10)
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "notes.txt").write_text("keep me")
    with pytest.raises(BagError, match="not a rosbag2 folder"):
        bag.convert_kitti(truth, precious, force=True)
    assert (precious / "notes.txt").read_text() == "keep me"


def test_no_poses_no_pose_topic(kitti_sequence, tmp_path):
    truth = kitti_sequence(n_frames=2, n_points=100, with_poses=False)
    summary = bag.convert_kitti(truth, tmp_path / "b")
    assert summary.counts == {"/points": 2} and summary.poses == 0
    with pytest.raises(BagError, match="no topic /gt/pose; it has: /points"):
        bag.read_gt_poses(summary.bag)


def test_inconsistent_folder_is_a_dataset_error(kitti_sequence, tmp_path):
    truth = kitti_sequence(n_frames=3, n_points=100)
    (truth.path / "velodyne" / "000001.bin").unlink()
    with pytest.raises(DatasetError, match="missing 000001"):
        bag.convert_kitti(truth, tmp_path / "b")
    assert not (tmp_path / "b").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["seq"]


def test_bad_arguments(kitti_sequence, tmp_path):
    truth = kitti_sequence(n_frames=2, n_points=10)
    with pytest.raises(BagError, match="stride must be >= 1"):
        bag.convert_kitti(truth, tmp_path / "b", stride=0)
    with pytest.raises(BagError, match="distinct"):
        bag.convert_kitti(truth, tmp_path / "b", points_topic="/x", pose_topic="/x")


# --------------------------------------------------------------------------- corruption

def _corrupt_copy(summary, tmp_path, how):
    """A copy of the bag folder whose .mcap is truncated or has flipped bytes."""
    dst = tmp_path / f"bad_{how}"
    shutil.copytree(summary.bag, dst)
    mcap = dst / summary.mcap.name
    size = mcap.stat().st_size
    if how == "truncated":
        os.truncate(mcap, size // 2)
    else:
        with open(mcap, "r+b") as f:
            f.seek(size // 2)
            chunk = f.read(16)
            f.seek(size // 2)
            f.write(bytes(b ^ 0xFF for b in chunk))
    return dst, mcap


@pytest.mark.parametrize("how", ["truncated", "flipped"])
def test_corrupt_bag_is_a_bag_error_naming_the_file(converted, tmp_path, how):
    _, summary = converted
    folder, mcap = _corrupt_copy(summary, tmp_path, how)
    detail = "truncated.*offset" if how == "truncated" else "CRC mismatch"
    with pytest.raises(BagError, match=f"{mcap.name}.*{detail}"):
        bag.validate_mcap(mcap)
    for path in (folder, mcap):
        with pytest.raises(BagError, match=mcap.name):
            list(bag.iter_scans(path))


def test_any_flipped_byte_is_caught(kitti_sequence, tmp_path):
    """Sealed CRCs cover every byte: validation refuses each flip; readers never leak
    another exception type."""
    truth = kitti_sequence(n_frames=2, n_points=50)
    summary = bag.convert_kitti(truth, tmp_path / "small")
    data = summary.mcap.read_bytes()
    full = list(bag.iter_scans(summary.bag))
    assert len(full) == 2
    target = tmp_path / "flip.mcap"
    for pos in sorted(set(np.linspace(0, len(data) - 1, 60).astype(int))):
        damaged = bytearray(data)
        damaged[pos] ^= 0x55
        target.write_bytes(damaged)
        with pytest.raises(BagError, match="flip.mcap"):
            bag.validate_mcap(target)
        assert_error_or_exact_prefix(target, full)


def test_unsealed_mcap_from_the_mcap_library_validates(tmp_path):
    """Our CRC checks agree with the reference writer's (chunk, data and summary CRCs)."""
    from mcap.writer import CompressionType, Writer

    path = tmp_path / "ref.mcap"
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE, enable_data_crcs=True, chunk_size=256)
        w.start(profile="ros2")
        sid = w.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
        cid = w.register_channel("/chatter", "cdr", sid)
        for i in range(20):
            w.add_message(cid, log_time=i, publish_time=i, data=b"\0\1\0\0" + bytes(40))
        w.finish()
    report = bag.validate_mcap(path)
    assert report["counts"] == {"/chatter": 20} and report["chunks"] > 1
    assert report["chunks_with_crc"] == report["chunks"] and report["data_crc"]
    assert report["summary_crc"]


def test_not_a_bag(tmp_path):
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(BagError, match="not a bag"):
        bag.bag_topics(tmp_path / "x.txt")
    with pytest.raises(BagError, match="no such bag"):
        bag.bag_topics(tmp_path / "missing")
    (tmp_path / "fake.mcap").write_bytes(b"not an mcap at all")
    with pytest.raises(BagError, match="fake.mcap"):
        bag.validate_mcap(tmp_path / "fake.mcap")
    with pytest.raises(BagError, match="fake.mcap"):
        bag.bag_topics(tmp_path / "fake.mcap")


# --------------------------------------------------------------------------- real scans

def test_convert_real_kitti_scans(shared_data, tmp_path):
    real = shared_data / "kitti_real_11" / "velodyne"
    if not (real / "000002.bin").is_file():
        pytest.skip(f"real KITTI scans not found at {real} (../shared/data)")
    seq = tmp_path / "real"
    (seq / "velodyne").mkdir(parents=True)
    for i in range(3):
        (seq / "velodyne" / f"{i:06d}.bin").symlink_to(real / f"{i:06d}.bin")
    (seq / "times.txt").write_text("0.0\n0.1\n0.2\n")
    (seq / "calib.txt").write_text("Tr: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    summary = bag.convert_kitti(seq, tmp_path / "real_bag")
    report = bag.validate_mcap(summary.bag)
    assert report["counts"] == {"/points": 3} and report["data_crc"]
    first = next(bag.iter_scans(summary.bag))
    raw = np.fromfile(real / "000000.bin", dtype=np.float32).reshape(-1, 4)
    np.testing.assert_array_equal(first.points, raw[:, :3])
    np.testing.assert_array_equal(first.intensity, raw[:, 3])


def test_real_kitti_poses_and_calib_round_trip(shared_data, kitti_sequence, tmp_path):
    gt = shared_data / "kitti_gt_poses"
    if not (gt / "poses" / "00.txt").is_file():
        pytest.skip(f"real KITTI ground truth not found at {gt} (../shared/data)")
    from integer_ros.io import kitti
    truth = kitti_sequence(n_frames=4, n_points=20)
    shutil.copy(gt / "calib_00-02.txt", truth.path / "calib.txt")
    lines = (gt / "poses" / "00.txt").read_text().splitlines()
    (truth.path / "poses.txt").write_text("\n".join(lines[100:104]) + "\n")
    expected = kitti.open_sequence(truth).poses
    _, T = bag.read_gt_poses(bag.convert_kitti(truth, tmp_path / "b").bag)
    # KITTI matrices have 7 digits, so they are rotations only to ~1e-7; a quaternion
    # carries the nearest rotation, hence the tolerance.
    np.testing.assert_allclose(T, expected, atol=1e-6)
