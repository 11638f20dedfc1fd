"""Yaw augmentation of the student's source scan in stage 2 (``student_yaw_deg``).

The teacher labels the pair as it came from the sensor; the student sees the source scan
turned about the sensor's z axis by ``R``.  Its own voxelisation of the turned scan keeps
one point per voxel, not the teacher's, so the labels move by geometry: a teacher label
``(i, j)`` becomes ``(m, j)`` where ``m`` is the student's source point nearest to the
teacher's point ``i`` (both are real points of the same scan); the pose that maps the
student's source into the target is ``T_target_source @ R^-1``.

Not in the paper (see ``TeacherStudentConfig.student_yaw_deg``).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..geometry import yaw_rotation


def draw_turn(gen: torch.Generator, max_deg: float) -> np.ndarray | None:
    """A ``(3, 3) float32`` yaw in ``[-max_deg, max_deg]`` from ``gen``; None when off."""
    if max_deg <= 0:
        return None
    u = float(torch.rand(1, generator=gen)[0])
    return yaw_rotation(math.radians((2 * u - 1) * max_deg)).astype(np.float32)


def turn_points(points: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``R @ p`` for every row of ``points`` ``(N, 3)``."""
    return (points @ R.T).astype(points.dtype, copy=False)


def turned_pose(T_target_source: torch.Tensor, R: np.ndarray) -> torch.Tensor:
    """The pose of the turned source: ``T_target_source @ [R^T | 0]``."""
    inv = torch.eye(4, dtype=T_target_source.dtype, device=T_target_source.device)
    inv[:3, :3] = torch.as_tensor(R.T, dtype=T_target_source.dtype,
                                  device=T_target_source.device)
    return T_target_source @ inv


def follow_labels(labels: torch.Tensor, kp_teacher: torch.Tensor, kp_turned: torch.Tensor,
                  R: np.ndarray, radius: float, chunk: int = 2048) -> torch.Tensor:
    """Teacher labels ``(K, 2)`` (rows of ``kp_teacher``, rows of the target) re-indexed to
    the student's turned source points ``kp_turned``; labels whose point has no student
    point within ``radius`` are dropped."""
    if len(labels) == 0 or len(kp_turned) == 0:
        return labels[:0]
    back = kp_turned @ torch.as_tensor(R, dtype=kp_turned.dtype, device=kp_turned.device)
    out = []
    for start in range(0, len(labels), chunk):
        lab = labels[start:start + chunk]
        d, m = torch.cdist(kp_teacher[lab[:, 0]], back).min(dim=1)
        keep = d < radius
        out.append(torch.stack([m[keep], lab[keep, 1]], 1))
    return torch.cat(out)
