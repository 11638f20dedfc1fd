"""A scan's up direction from its horizontal surfaces, and the rotation that levels it.

A sensor that tilts (carried by hand, on a robot that pitches, on a car on a hill
crest) sees the same scene turned about a horizontal axis, and a network trained on
upright scans describes it differently: two scans of one place tilted 15 deg apart
match badly. Most scans show ground, floors or table tops: the normals of keypoints
within 35, then 15, then 8 deg of the running estimate (starting from the sensor's z)
average to the scene's up direction, and the smallest rotation taking it onto +z levels
the scan (:func:`levelled`). The register node and the CLI describe each scan
levelled with ``data.level`` and turn the keypoints back into the scan's frame, so the
poses are those of the scans as given. The yaw is left as it is: that is the network's
to handle (``model.checkpoint: turned50`` for sensors that turn).
"""

from __future__ import annotations

import math

import numpy as np

# up_direction's rounds: the normals within this many degrees of the last estimate
ROUNDS_DEG = (35.0, 15.0, 8.0)
MIN_NORMALS = 50  # fewer horizontal-surface normals at some round: the scan is taken as level
# normals taken at most at this many keypoints, evenly strided: on the 11 real KITTI scans
# (0.5 m, 40 m crop, ~8k keypoints) 1024 find the up that 4096 find to within 0.15 deg
MAX_QUERIES = 1024


def up_direction(keypoints: np.ndarray, normal_radius: float, max_nn: int = 30,
                 max_queries: int = MAX_QUERIES,
                 min_normals: int = MIN_NORMALS) -> np.ndarray | None:
    """The scan's up direction (unit, sensor frame): the mean normal of the keypoints
    whose normal lies within each of :data:`ROUNDS_DEG` of the last estimate in turn.

    Args:
        keypoints: ``(N, 3)`` points, one per voxel, z roughly up (within 35 deg).
        normal_radius: neighbourhood radius of the normals (m), ~3 voxels.
        max_queries: normals at most at this many keypoints, evenly strided (their
            neighbourhoods come from all keypoints).

    Returns:
        The unit up vector, or None where fewer than ``min_normals`` normals are that
        close at some round (no ground in view).
    """
    from integer_ros.registration import neighbourhood

    pts = np.asarray(keypoints, dtype=np.float64).reshape(-1, 3)
    if len(pts) < max(3, min_normals):
        return None
    n = neighbourhood.strided_normals(pts, normal_radius, max_nn, max_queries)
    n = n[np.einsum("ij,ij->i", n, n) > 0.25]  # keypoints with too few neighbours: none
    n[n[:, 2] < 0] *= -1.0  # towards +z
    up = np.array([0.0, 0.0, 1.0])
    for deg in ROUNDS_DEG:
        near = n[n @ up > math.cos(math.radians(deg))]
        if len(near) < min_normals:
            return None
        up = near.mean(axis=0)
        up /= np.linalg.norm(up)
    return up


def level_rotation(up: np.ndarray) -> np.ndarray:
    """The smallest rotation (3x3) taking ``up`` onto +z."""
    from integer_ros.geometry import rotation_about_axis

    u = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    axis = np.array([u[1], -u[0], 0.0])  # u x z
    s, c = float(np.linalg.norm(axis)), float(u[2])
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    return rotation_about_axis(axis, math.atan2(s, c))


def levelled(points: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray | None]:
    """``(points levelled, the rotation)``: keypoints one per ``voxel_size`` voxel, normals
    over 3 voxels; ``(points, None)`` where :func:`up_direction` finds no up."""
    from integer_ros.model.sparse.tensor import voxelize_fast

    pts = np.asarray(points)
    if len(pts) == 0:
        return pts, None
    up = up_direction(pts[voxelize_fast(pts, voxel_size)[1]], 3.0 * voxel_size)
    if up is None:
        return pts, None
    rot = level_rotation(up)
    return pts @ rot.T.astype(pts.dtype, copy=False), rot
