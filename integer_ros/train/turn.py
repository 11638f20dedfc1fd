"""Yaw augmentation of the student's source scan in stage 2 (``student_yaw_deg``).

The teacher labels the pair as it came from the sensor; the student sees the source scan
turned about the sensor's z axis by ``T_turned_source``.  Its own voxelisation of the turned scan keeps
one point per voxel, not the teacher's, so the labels move by geometry: a teacher label
``(i, j)`` becomes ``(m, j)`` where ``m`` is the student's source point nearest to the
teacher's point ``i`` (both are real points of the same scan); the pose that maps the
student's source into the target is ``T_target_source @ T_turned_source^-1``.

Not in the paper (see ``TeacherStudentConfig.student_yaw_deg``).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from integer_ros.geometry import invert, make_transform, yaw_rotation
from integer_ros.train.fgc import nn_pairs


def draw_turn(gen: torch.Generator, max_deg: float) -> np.ndarray | None:
    """``T_turned_source`` ``(4, 4)``: a yaw in ``[-max_deg, max_deg]`` drawn from ``gen``
    (apply it with :func:`~integer_ros.geometry.transform_points`); None when off."""
    if max_deg <= 0:
        return None
    u = float(torch.rand(1, generator=gen)[0])
    return make_transform(yaw_rotation(math.radians((2 * u - 1) * max_deg)), np.zeros(3))


def turned_pose(T_target_source: torch.Tensor, T_turned_source: np.ndarray) -> torch.Tensor:
    """The pose of the turned source: ``T_target_source @ T_turned_source^-1``."""
    inv = torch.as_tensor(invert(T_turned_source), dtype=T_target_source.dtype,
                          device=T_target_source.device)
    return T_target_source @ inv


def follow_labels(labels: torch.Tensor, kp_teacher: torch.Tensor, kp_turned: torch.Tensor,
                  T_turned_source: np.ndarray, radius: float) -> torch.Tensor:
    """Teacher labels ``(K, 2)`` (rows of ``kp_teacher``, rows of the target) re-indexed to
    the student's turned source points ``kp_turned``; labels whose point has no student
    point within ``radius`` are dropped."""
    if len(labels) == 0 or len(kp_turned) == 0:
        return labels[:0]
    T = torch.as_tensor(T_turned_source, dtype=kp_turned.dtype, device=kp_turned.device)
    rows = torch.arange(len(labels), device=labels.device)
    hit = nn_pairs(kp_teacher[labels[:, 0]], kp_turned, T, radius, rows)  # (label, point)
    return torch.stack([hit[:, 1], labels[hit[:, 0], 1]], 1)
