"""Rotation augmentation of training pairs (config section ``rotation``; not in the paper).

Each scan of a pair is turned on its own about the sensor's z axis by a yaw drawn from
``[-yaw_deg, yaw_deg]`` (180: the full circle) and tilted by up to ``tilt_deg`` about a
random horizontal axis: ``x_s' = R_s x_s``, ``x_t' = R_t x_t``.  A label pose follows as

    T'_target_source = R_t @ T_target_source @ R_s^-1,

so one description serves any heading and the yaw priors are not needed.

Stage 1 (STI) turns the two fragments (:func:`rotate_fragments`).  In stage 2 the teacher
labels the pair as it came from the sensor; the student sees both scans turned.  Its
voxels of a turned scan are chosen so that the teacher's labelled points survive as they
are: the turned cloud is the teacher's keypoints followed by the dense points
(:func:`student_cloud`), and voxelisation keeps the first point of each voxel, so every
occupied voxel is the one the dense scan occupies and a voxel holding a teacher keypoint
is represented by that very point.  A label ``(i, j)`` then moves to the student rows of
``R_s kp_s[i]`` and ``R_t kp_t[j]`` exactly (:func:`follow_labels`); a label whose point
shares its new voxel with another keypoint is dropped.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import torch

from integer_ros.geometry import (
    invert,
    make_transform,
    rotation_about_axis,
    transform_points,
    yaw_rotation,
)


def _uniform(rng, n: int = 1) -> np.ndarray:
    """``n`` uniforms in [0, 1) from a numpy Generator or a torch Generator."""
    if isinstance(rng, np.random.Generator):
        return rng.uniform(size=n)
    return torch.rand(n, generator=rng, dtype=torch.float64).numpy()


def draw_rotation(rng, yaw_deg: float, tilt_deg: float) -> np.ndarray:
    """A ``(4, 4)`` rotation: yaw in ``[-yaw_deg, yaw_deg]``, then a tilt of up to
    ``tilt_deg`` about a random horizontal axis (``rng``: numpy or torch generator)."""
    u = _uniform(rng, 3)
    R = yaw_rotation(math.radians((2 * u[0] - 1) * yaw_deg))
    if tilt_deg > 0:
        axis = np.array([math.cos(2 * math.pi * u[1]), math.sin(2 * math.pi * u[1]), 0.0])
        R = rotation_about_axis(axis, math.radians(u[2] * tilt_deg)) @ R
    return make_transform(R, np.zeros(3))


def draw_pair(rng, cfg) -> tuple[np.ndarray, np.ndarray] | None:
    """``(R_s, R_t)`` for one pair from a :class:`RotationConfig`; None when it is off
    or the pair falls outside ``cfg.fraction`` (a fraction of 1 draws no extra number)."""
    if cfg.yaw_deg <= 0 and cfg.tilt_deg <= 0:
        return None
    if cfg.fraction < 1 and _uniform(rng)[0] >= cfg.fraction:
        return None
    return (draw_rotation(rng, cfg.yaw_deg, cfg.tilt_deg),
            draw_rotation(rng, cfg.yaw_deg, cfg.tilt_deg))


def rotated_pose(T_target_source, R_s: np.ndarray, R_t: np.ndarray):
    """``R_t @ T @ R_s^-1`` for a numpy or torch ``(4, 4)`` pose."""
    if isinstance(T_target_source, torch.Tensor):
        like = dict(dtype=T_target_source.dtype, device=T_target_source.device)
        return (torch.as_tensor(R_t, **like) @ T_target_source
                @ torch.as_tensor(invert(R_s), **like))
    return R_t @ np.asarray(T_target_source, np.float64) @ invert(R_s)


def rotate_fragments(frag, R_s: np.ndarray, R_t: np.ndarray):
    """An STI :class:`~integer_ros.train.sti.FragmentPair` with each fragment turned."""
    return replace(frag, source=transform_points(R_s, frag.source).astype(np.float32),
                   target=transform_points(R_t, frag.target).astype(np.float32),
                   T_target_source=rotated_pose(frag.T_target_source, R_s, R_t))


def student_cloud(keypoints: np.ndarray, dense: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The student's input for a turned scan: its teacher keypoints first, then the dense
    points, all turned by ``R`` (the keypoints are dense points: no voxel is added)."""
    return transform_points(R, np.concatenate([keypoints, dense])).astype(np.float32)


def teacher_rows(point_index: np.ndarray, num_keypoints: int) -> np.ndarray:
    """``(num_keypoints,)``: the student row representing each teacher keypoint, -1 where
    another point represents its voxel (``point_index``: input row of each student row)."""
    out = np.full(num_keypoints, -1, dtype=np.int64)
    rows = np.flatnonzero(point_index < num_keypoints)
    out[point_index[rows]] = rows
    return out


def follow_labels(labels: torch.Tensor, rows_s: np.ndarray,
                  rows_t: np.ndarray) -> torch.Tensor:
    """Teacher labels ``(K, 2)`` moved to the student's rows of the turned scans; labels
    whose point is not a student keypoint are dropped."""
    if len(labels) == 0:
        return labels
    lab = labels.cpu().numpy()
    i, j = rows_s[lab[:, 0]], rows_t[lab[:, 1]]
    keep = (i >= 0) & (j >= 0)
    return torch.as_tensor(np.stack([i[keep], j[keep]], 1), dtype=labels.dtype,
                           device=labels.device)
