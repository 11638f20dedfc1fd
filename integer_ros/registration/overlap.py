"""Geometric check of a registration: how much above-ground structure it overlaps.

A wrong pose between two street scans still aligns the road surface, so neither the
SC2-PCR inlier count nor an overlap over all points tells it from a right one well (a
wrong yaw finds 30-80 inliers on road structure).  Walls, poles and trees only overlap
under the right pose.  On validation sequence sim 07 (89 pairs, 534 poses from the
student with and without yaw priors) every right pose overlapped 0.35-0.88 of the
source's above-ground keypoints within 0.6 m, every wrong one at most 0.28.

Pure numpy + compiled neighbourhood queries (neighbourhood.py); no rclpy.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from integer_ros.geometry import transform_points
from integer_ros.registration import neighbourhood


def above_ground(points: np.ndarray, height: float) -> np.ndarray:
    """Mask of points more than ``height`` above the scan's ground level.

    The ground level is the 10th percentile of z in the sensor frame: most returns near a
    ground vehicle's LiDAR are road.  Robust to the mounting height; assumes z is up.
    """
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    ground = np.percentile(points[:, 2], 10.0)
    return points[:, 2] > ground + height


def overlap_scorer(source: np.ndarray, target: np.ndarray, radius: float,
                   height: float = 0.7) -> Callable[[np.ndarray], float]:
    """``score(T_target_source)``: share of the source's above-ground points within
    ``radius`` of a target point under that pose.

    The above-ground selection and the target cloud are built once per pair, so scoring
    several candidate poses (yaw_priors.py) repeats only the transform and the query.

    Args:
        source, target: ``(N, 3)`` / ``(M, 3)`` points (keypoints: one per voxel).
        radius: match distance (m), e.g. SC2-PCR's inlier threshold.
        height: above-ground margin (m), see :func:`above_ground`.

    Returns:
        the scorer; it returns a share in [0, 1], 0 when the source has no above-ground
        point or the target is empty.
    """
    src = np.asarray(source, dtype=np.float64)
    src = src[above_ground(src, height)]
    if len(src) == 0 or len(target) == 0:
        return lambda T_target_source: 0.0
    grid = neighbourhood.Grid(target, radius)  # compiled queries, GIL released

    def score(T_target_source: np.ndarray) -> float:
        moved = transform_points(np.asarray(T_target_source, dtype=np.float64), src)
        return float(neighbourhood.within(grid, moved).mean())

    return score


def overlap(source: np.ndarray, target: np.ndarray, T_target_source: np.ndarray,
            radius: float, height: float = 0.7) -> float:
    """One pose's score (:func:`overlap_scorer`)."""
    return overlap_scorer(source, target, radius, height)(T_target_source)
