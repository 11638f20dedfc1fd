"""`integer-ros simulate` on a plain clone: no KITTI ground truth beside it."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def _simulate(tmp_path, *args, poses_env=None):
    env = dict(os.environ, INTEGER_ROS_KITTI_POSES=str(poses_env or tmp_path / "no_kitti"))
    return subprocess.run([sys.executable, "-m", "integer_ros", "simulate", *args, "--frames",
                           "2", "--sensor", "vlp16", "--quiet"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)


def test_without_kitti_poses_falls_back_to_procedural_and_says_so(tmp_path):
    out = tmp_path / "seq"
    proc = _simulate(tmp_path, str(out))
    assert proc.returncode == 0, proc.stderr
    assert "driving procedural trajectories" in proc.stderr
    assert "--kitti-poses DIR" in proc.stderr
    assert len(list((out / "velodyne").glob("*.bin"))) == 2
    poses = np.loadtxt(out / "poses.txt").reshape(-1, 12)
    assert len(poses) == 2 and np.linalg.norm(poses[1, [3, 7, 11]] - poses[0, [3, 7, 11]]) > 0.1


def test_a_named_kitti_source_is_never_replaced(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    proc = _simulate(tmp_path, str(tmp_path / "a"), "--kitti-poses", str(empty))
    assert proc.returncode == 2 and "no KITTI trajectory" in proc.stderr, proc.stderr
    proc = _simulate(tmp_path, str(tmp_path / "b"), "--trajectory", "kitti:04")
    assert proc.returncode == 2 and "no KITTI trajectory" in proc.stderr, proc.stderr
    assert "procedural trajectories" not in proc.stderr
