"""KITTI layout (scans, calib, poses, times, sequences) and cloud file reading."""

import shutil

import numpy as np
import pytest

from integer_ros.errors import CloudFormatError, DatasetError
from integer_ros.io import kitti
from integer_ros.io.cloud_files import read_cloud

# --------------------------------------------------------------------------- sequence

def test_open_sequence(kitti_sequence):
    truth = kitti_sequence(n_frames=4)
    seq = kitti.open_sequence(truth)
    assert len(seq) == 4 and [p.name for p in seq.scan_paths][-1] == "000003.bin"
    np.testing.assert_allclose(seq.times, truth.times)
    np.testing.assert_allclose(seq.Tr, truth.Tr, atol=1e-11)
    np.testing.assert_allclose(seq.poses, truth.T_world_velo, atol=1e-9)
    np.testing.assert_allclose(seq.poses[0], np.eye(4), atol=1e-12)
    cloud = seq.read(2)
    np.testing.assert_array_equal(cloud.points, truth.scans[2][:, :3])
    np.testing.assert_array_equal(cloud.intensity, truth.scans[2][:, 3])
    assert cloud.frame_id == "velodyne" and cloud.stamp_ns == round(truth.times[2] * 1e9)


def test_open_sequence_without_poses_and_external_poses(kitti_sequence, tmp_path):
    truth = kitti_sequence(n_frames=3)
    moved = tmp_path / "00.txt"
    shutil.move(truth.path / "poses.txt", moved)
    assert kitti.open_sequence(truth).poses is None
    seq = kitti.open_sequence(truth, poses_path=moved)
    np.testing.assert_allclose(seq.poses, truth.T_world_velo, atol=1e-9)


def _break(path, how):
    """Make a fixture sequence inconsistent in one way."""
    velodyne = path / "velodyne"
    if how == "no velodyne":
        shutil.rmtree(velodyne)
    elif how == "empty velodyne":
        for p in velodyne.iterdir():
            p.unlink()
    elif how == "gap":
        (velodyne / "000002.bin").unlink()
    elif how == "bad name":
        shutil.copy(velodyne / "000000.bin", velodyne / "scan.bin")
    elif how == "odd size":
        with open(velodyne / "000001.bin", "ab") as f:
            f.write(b"\0" * 5)
    elif how == "times short":
        lines = (path / "times.txt").read_text().splitlines()
        (path / "times.txt").write_text("\n".join(lines[:-1]) + "\n")
    elif how == "times decreasing":
        lines = (path / "times.txt").read_text().splitlines()
        lines[1], lines[2] = lines[2], lines[1]
        (path / "times.txt").write_text("\n".join(lines) + "\n")
    elif how == "no times":
        (path / "times.txt").unlink()
    elif how == "poses long":
        with open(path / "poses.txt", "a") as f:
            f.write(" ".join(["0"] * 12) + "\n")
    elif how == "poses 11 numbers":
        lines = (path / "poses.txt").read_text().splitlines()
        lines[1] = " ".join(lines[1].split()[:11])
        (path / "poses.txt").write_text("\n".join(lines) + "\n")
    elif how == "calib without Tr":
        lines = (path / "calib.txt").read_text().splitlines()
        (path / "calib.txt").write_text("\n".join(x for x in lines if not x.startswith("Tr")))
    elif how == "calib Tr not rigid":
        text = (path / "calib.txt").read_text().replace("Tr: ", "Tr: 2 0 0 0 0 0 0 0 0 0 0 0 #")
        (path / "calib.txt").write_text(text.split("#")[0] + "\n")


BROKEN = {
    "no velodyne": "no velodyne/ folder",
    "empty velodyne": "no .bin scans",
    "gap": "without gaps; missing 000002",
    "bad name": "must be frame numbers",
    "odd size": "not a whole number of 16-byte points",
    "times short": "times.txt has 4 lines for 5 scans",
    "times decreasing": "times.txt:3: times must strictly increase",
    "no times": "missing times.txt",
    "poses long": "6 poses for 5 scans",
    "poses 11 numbers": "poses.txt:2: 11 numbers",
    "calib without Tr": "no Tr line",
    "calib Tr not rigid": "not a rotation",
}


@pytest.mark.parametrize("how", list(BROKEN))
def test_inconsistent_sequence_is_refused(kitti_sequence, how):
    truth = kitti_sequence(n_frames=5, n_points=64)
    _break(truth.path, how)
    with pytest.raises(DatasetError, match=BROKEN[how]):
        kitti.open_sequence(truth)


def test_missing_folder(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        kitti.open_sequence(tmp_path / "nope")


# --------------------------------------------------------------------------- files

def test_poses_round_trip_and_frame_conversion(tmp_path, kitti_sequence):
    truth = kitti_sequence(n_frames=6, n_points=16)
    kitti.write_poses(tmp_path / "p.txt", truth.T_world_velo)
    back = kitti.read_poses(tmp_path / "p.txt")
    np.testing.assert_array_equal(back, truth.T_world_velo)  # 17 digits: exact
    T_cam = kitti.velo_to_cam_poses(truth.T_world_velo, truth.Tr)
    np.testing.assert_allclose(T_cam, truth.T_world_cam, atol=1e-12)
    np.testing.assert_allclose(kitti.cam_to_velo_poses(T_cam, truth.Tr), truth.T_world_velo,
                               atol=1e-12)
    with pytest.raises(DatasetError, match=r"expected \(N, 4, 4\)"):
        kitti.write_poses(tmp_path / "bad.txt", np.eye(4))


def test_read_calib_skips_text_values(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text("calib_time: 15-Mar-2012 11:37:16\nTr_velo_to_cam: 1 0 0 1 0 1 0 2 0 0 1 3\n")
    calib = kitti.read_calib(path)
    assert list(calib) == ["Tr_velo_to_cam"]
    np.testing.assert_array_equal(kitti.velo_to_cam(calib)[:3, 3], [1, 2, 3])


def test_read_times_error_names_the_line(tmp_path):
    (tmp_path / "times.txt").write_text("0.0\n0.1\nabc\n")
    with pytest.raises(DatasetError, match="times.txt:3"):
        kitti.read_times(tmp_path / "times.txt")


def test_read_cloud_formats(tmp_path):
    rng = np.random.default_rng(3)
    xyzi = rng.normal(size=(100, 4)).astype(np.float32)
    xyzi.tofile(tmp_path / "a.bin")
    np.save(tmp_path / "b.npy", xyzi)
    np.save(tmp_path / "c.npy", xyzi[:, :3].astype(np.float64))
    cloud = read_cloud(tmp_path / "a.bin")
    np.testing.assert_array_equal(cloud.points, xyzi[:, :3])
    np.testing.assert_array_equal(cloud.intensity, xyzi[:, 3])
    np.testing.assert_array_equal(read_cloud(tmp_path / "b.npy").intensity, xyzi[:, 3])
    assert read_cloud(tmp_path / "c.npy").intensity is None
    np.testing.assert_array_equal(kitti.read_scan(tmp_path / "a.bin").points, xyzi[:, :3])


def test_read_cloud_pcd_ply(tmp_path):
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(4)
    pts = rng.normal(size=(50, 3)).astype(np.float32)
    pcd = o3d.t.geometry.PointCloud()
    pcd.point.positions = o3d.core.Tensor(pts)
    pcd.point.intensity = o3d.core.Tensor(np.arange(50, dtype=np.float32).reshape(-1, 1))
    for ext in ("pcd", "ply"):
        assert o3d.t.io.write_point_cloud(str(tmp_path / f"x.{ext}"), pcd)
        cloud = read_cloud(tmp_path / f"x.{ext}")
        np.testing.assert_allclose(cloud.points, pts, atol=1e-6)
        np.testing.assert_array_equal(cloud.intensity, np.arange(50, dtype=np.float32))
    (tmp_path / "bad.pcd").write_text("garbage")
    with pytest.raises(CloudFormatError, match="bad.pcd: Open3D could not read"):
        read_cloud(tmp_path / "bad.pcd")


def test_read_cloud_errors(tmp_path):
    with pytest.raises(CloudFormatError, match="no such point cloud file"):
        read_cloud(tmp_path / "missing.bin")
    (tmp_path / "odd.bin").write_bytes(b"\0" * 20)
    with pytest.raises(CloudFormatError, match="20 bytes is not a multiple of 16"):
        read_cloud(tmp_path / "odd.bin")
    (tmp_path / "x.xyz").write_text("1 2 3\n")
    with pytest.raises(CloudFormatError, match="unknown point cloud extension '.xyz'"):
        read_cloud(tmp_path / "x.xyz")
    np.save(tmp_path / "bad.npy", np.zeros((4, 5)))
    with pytest.raises(CloudFormatError, match=r"\(N, 3\) or \(N, 4\)"):
        read_cloud(tmp_path / "bad.npy")


# --------------------------------------------------------------------------- real KITTI

@pytest.fixture
def gt_poses_dir(shared_data):
    path = shared_data / "kitti_gt_poses"
    if not (path / "poses" / "00.txt").is_file():
        pytest.skip(f"real KITTI ground truth not found at {path} (../shared/data)")
    return path


def test_real_kitti_poses_and_calib(gt_poses_dir):
    T_cam = kitti.read_poses(gt_poses_dir / "poses" / "00.txt")
    assert T_cam.shape == (4541, 4, 4)
    calib = kitti.read_calib(gt_poses_dir / "calib_00-02.txt")
    assert {"P0", "Tr"} <= set(calib)
    Tr = kitti.velo_to_cam(calib)
    T_velo = kitti.cam_to_velo_poses(T_cam, Tr)
    np.testing.assert_allclose(T_velo[0], np.eye(4), atol=1e-6)
    np.testing.assert_allclose(kitti.velo_to_cam_poses(T_velo, Tr), T_cam, atol=1e-9)
    # velodyne x is forward: sequence 00 starts driving along +x of the first LiDAR frame
    assert T_velo[50, 0, 3] > 10 * abs(T_velo[50, 1, 3])
    assert len(kitti.read_times(gt_poses_dir / "times_00.txt")) == 4541


def test_real_kitti_scan(shared_data):
    path = shared_data / "kitti_real_11" / "velodyne" / "000000.bin"
    if not path.is_file():
        pytest.skip(f"real KITTI scan not found at {path} (../shared/data)")
    cloud = kitti.read_scan(path)
    assert 100_000 < len(cloud) < 140_000 and cloud.points.dtype == np.float32
    assert np.linalg.norm(cloud.points, axis=1).max() < 130
