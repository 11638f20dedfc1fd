"""Shared fixtures.

The ROS environment is set at import time, before any test module can import rclpy:
DDS discovery stays on the loopback interface and every test session gets its own
random domain, so parallel sessions on one machine never hear each other.
"""

import os
import random
import sys

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(1, 200))
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)  # where the PyPI ROS wheels live

from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Callable  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from integer_ros.geometry import invert, make_transform, rotation_about_axis  # noqa: E402

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def pytest_configure(config) -> None:
    """With INTEGER_ROS_REQUIRE_ROS=1 a missing ROS stack fails the run before any skip.

    (test/ros/conftest.py may already have stopped the run: ``import_ros`` exits too.)"""
    from ros_support import ros_problems, ros_required, stop

    if ros_required():
        problems = ros_problems()
        if problems:
            stop(problems)


@pytest.fixture(scope="session", autouse=True)
def ros_env() -> dict[str, str]:
    """The ROS variables of this session (set above, re-asserted here)."""
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return {k: os.environ[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID")}


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` (real KITTI files); tests skip when a part is absent."""
    return SHARED_DATA


# --------------------------------------------------------------------------- KITTI fixture

@dataclass
class SyntheticSequence:
    """A KITTI-format sequence written by :func:`kitti_sequence`, with its ground truth."""

    path: Path
    scans: list[np.ndarray]  # each (M, 4) float32 x y z reflectance, as written
    times: np.ndarray  # (N,) seconds
    Tr: np.ndarray  # (4, 4) T_cam_velo
    T_world_velo: np.ndarray | None  # (N, 4, 4), T_world_velo[0] = I
    T_world_cam: np.ndarray | None  # (N, 4, 4), what poses.txt holds

    def __fspath__(self) -> str:
        return str(self.path)

    def __len__(self) -> int:
        return len(self.scans)


def _calib_tr() -> np.ndarray:
    """A KITTI-like velodyne -> cam0 transform (axis swap plus a small tilt)."""
    swap = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])
    R = rotation_about_axis(np.array([0.3, -0.2, 1.0]), np.radians(0.7)) @ swap
    return make_transform(R, [-0.012, -0.054, -0.292])


def _trajectory(times: np.ndarray) -> np.ndarray:
    """(N, 4, 4) smooth drive: 8 m/s forward, a slow weave, small pitch/roll."""
    poses = []
    for t in times:
        x, y, z = 8.0 * t, 2.0 * np.sin(0.5 * t), 0.1 * np.sin(0.3 * t)
        yaw = np.arctan2(1.0 * np.cos(0.5 * t), 8.0)
        R = (rotation_about_axis([0, 0, 1], yaw) @ rotation_about_axis([0, 1, 0], 0.01 * np.sin(t))
             @ rotation_about_axis([1, 0, 0], 0.02 * np.cos(t)))
        poses.append(make_transform(R, [x, y, z]))
    poses = np.asarray(poses)
    return invert(poses[0]) @ poses  # the world is the first LiDAR frame


def _scan(rng: np.random.Generator, n_points: int) -> np.ndarray:
    """(n_points, 4) float32: ground ring, two walls and a box, random reflectance."""
    n_ground, n_wall = n_points // 2, n_points // 5
    n_box = n_points - n_ground - 2 * n_wall
    r, a = rng.uniform(3.0, 40.0, n_ground), rng.uniform(-np.pi, np.pi, n_ground)
    ground = np.c_[r * np.cos(a), r * np.sin(a), np.full(n_ground, -1.73)]
    walls = [np.c_[rng.uniform(-30, 30, n_wall), np.full(n_wall, side),
                   rng.uniform(-1.7, 3.0, n_wall)] for side in (-9.0, 11.0)]
    box = rng.uniform([5, -2, -1.7], [7, 0, 0.3], size=(n_box, 3))
    xyz = np.concatenate([ground, *walls, box]) + rng.normal(0, 0.01, (n_points, 3))
    return np.c_[xyz, rng.uniform(0, 1, n_points)].astype(np.float32)


@pytest.fixture
def kitti_sequence(tmp_path: Path) -> Callable[..., SyntheticSequence]:
    """Factory: ``kitti_sequence(n_frames=5, n_points=1500, with_poses=True, seed=0,
    name="seq", dt=0.1)`` writes a KITTI odometry folder into ``tmp_path / name``."""

    def make(n_frames: int = 5, n_points: int = 1500, with_poses: bool = True, seed: int = 0,
             name: str = "seq", dt: float = 0.1) -> SyntheticSequence:
        rng = np.random.default_rng(seed)
        root = tmp_path / name
        (root / "velodyne").mkdir(parents=True)
        scans = [_scan(rng, n_points) for _ in range(n_frames)]
        for i, scan in enumerate(scans):
            scan.tofile(root / "velodyne" / f"{i:06d}.bin")
        times = np.arange(n_frames) * dt + rng.uniform(0, 0.002, n_frames)
        np.savetxt(root / "times.txt", times, fmt="%.6e")
        times = np.loadtxt(root / "times.txt", ndmin=1)  # what the file now says
        Tr = _calib_tr()
        P = "7.188560000000e+02 0 6.071928000000e+02 0 0 7.188560000000e+02 1.852157e+02 0 0 0 1 0"
        lines = [f"P{k}: {P}" for k in range(4)]
        lines.append("Tr: " + " ".join(f"{v:.12e}" for v in Tr[:3].ravel()))
        (root / "calib.txt").write_text("\n".join(lines) + "\n")
        T_velo = T_cam = None
        if with_poses:
            T_velo = _trajectory(times)
            T_cam = Tr @ T_velo @ invert(Tr)
            np.savetxt(root / "poses.txt", T_cam[:, :3, :].reshape(-1, 12), fmt="%.12e")
        return SyntheticSequence(root, scans, times, Tr, T_velo, T_cam)

    return make


@pytest.fixture
def one_torch_thread():
    """One torch thread and a fixed seed for the test (restored afterwards)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    yield
    torch.set_num_threads(threads)
