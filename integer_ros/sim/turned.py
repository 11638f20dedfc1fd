"""A KITTI sequence with every scan turned about z by its own random yaw.

Validation of rotation robustness: scan ``i`` becomes ``R_i x`` and its pose
``T_world_velo R_i^-1``, so every pair of the turned sequence has the true relative pose
``R_j T_ji R_i^-1`` and the same pairs (same distances) as the original; evaluating both
sequences shows what a random heading costs a method.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from integer_ros.geometry import invert, make_transform, transform_points, yaw_rotation
from integer_ros.sim.kitti_format import write_calib, write_poses, write_scan, write_times
from integer_ros.sim.sequence import prepare_output


def turn_sequence(seq_dir: str | Path, out_dir: str | Path, seed: int = 0,
                  max_yaw_deg: float = 180.0, force: bool = False) -> np.ndarray:
    """Write ``seq_dir`` (a KITTI folder with poses) turned scan by scan into ``out_dir``.

    Returns:
        ``(N,)`` the yaw (deg) of each scan, drawn uniformly from [-max, max] by ``seed``.
    """
    from integer_ros.io.cloud_files import read_bin
    from integer_ros.io.kitti import open_sequence

    seq = open_sequence(seq_dir)
    if seq.poses is None:
        raise ValueError(f"{seq_dir}: no poses; a turned sequence needs them")
    out = prepare_output(out_dir, force)
    yaws = np.random.default_rng([seed, 77]).uniform(-max_yaw_deg, max_yaw_deg, len(seq))
    poses = np.empty_like(seq.poses)
    for i, path in enumerate(seq.scan_paths):
        R = make_transform(yaw_rotation(np.radians(yaws[i])), np.zeros(3))
        cloud = read_bin(path)
        pts = transform_points(R, cloud.points).astype(np.float32)
        inten = cloud.intensity if cloud.intensity is not None else np.zeros(len(pts))
        write_scan(out / "velodyne" / path.name, np.c_[pts, inten].astype(np.float32))
        poses[i] = seq.poses[i] @ invert(R)
    write_poses(out / "poses.txt", poses, seq.Tr)
    write_calib(out / "calib.txt", seq.Tr)
    write_times(out / "times.txt", seq.times)
    return yaws
