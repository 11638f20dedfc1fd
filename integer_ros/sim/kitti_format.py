"""Writers for the KITTI odometry sequence layout (the readers live in ``kitti.py``).

``velodyne/NNNNNN.bin`` float32 x y z reflectance; ``poses.txt`` cam0 poses (12 numbers a
line, frame 0 the identity); ``calib.txt`` P0..P3 and ``Tr`` (velodyne -> cam0);
``times.txt`` seconds.  Number formats follow the KITTI files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from integer_ros.errors import SimulationError
from integer_ros.geometry import invert

# KITTI odometry sequence 00 calibration: the camera matrices and Tr (velodyne -> cam0).
KITTI_P = {
    "P0": [718.856, 0.0, 607.1928, 0.0, 0.0, 718.856, 185.2157, 0.0, 0.0, 0.0, 1.0, 0.0],
    "P1": [718.856, 0.0, 607.1928, -386.1448, 0.0, 718.856, 185.2157, 0.0, 0.0, 0.0, 1.0,
           0.0],
    "P2": [718.856, 0.0, 607.1928, 45.38225, 0.0, 718.856, 185.2157, -0.1130887, 0.0, 0.0,
           1.0, 0.003779761],
    "P3": [718.856, 0.0, 607.1928, -337.2877, 0.0, 718.856, 185.2157, 2.369057, 0.0, 0.0,
           1.0, 0.004915215],
}
KITTI_TR_00 = np.array([
    [4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02],
    [-7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02],
    [9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01],
    [0.0, 0.0, 0.0, 1.0]])


def _row(values: np.ndarray) -> str:
    return " ".join(f"{v:.12e}" for v in np.asarray(values, np.float64).ravel())


def write_scan(path: Path, points: np.ndarray) -> None:
    """``(N, 4)`` float32 x y z reflectance as a KITTI ``.bin``."""
    if points.ndim != 2 or points.shape[1] != 4:
        raise SimulationError(f"scan must be (N, 4), got {points.shape}")
    np.ascontiguousarray(points, dtype="<f4").tofile(path)


def velo_to_cam_poses(T_world_velo: np.ndarray, Tr: np.ndarray) -> np.ndarray:
    """``(N, 4, 4)`` cam0 poses in the cam0 frame of scan 0: ``Tr inv(T_0) T_i inv(Tr)``."""
    T_rel = invert(T_world_velo[0]) @ T_world_velo  # frame 0 at the identity
    return Tr @ T_rel @ invert(Tr)


def write_poses(path: Path, T_world_velo: np.ndarray, Tr: np.ndarray) -> None:
    """KITTI ``poses.txt``: the top 3x4 of each cam0 pose, one line per scan."""
    T_cam = velo_to_cam_poses(T_world_velo, Tr)
    T_cam[0] = np.eye(4)  # exact, not 1e-17 round-off
    path.write_text("".join(_row(T[:3, :4]) + "\n" for T in T_cam))


def write_calib(path: Path, Tr: np.ndarray) -> None:
    lines = [f"{k}: {_row(np.array(v))}" for k, v in KITTI_P.items()]
    lines.append(f"Tr: {_row(Tr[:3, :4])}")
    path.write_text("\n".join(lines) + "\n")


def write_times(path: Path, times: np.ndarray) -> None:
    path.write_text("".join(f"{t:.6e}\n" for t in times))
