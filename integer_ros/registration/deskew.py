"""Motion compensation of one LiDAR sweep with a constant-velocity model.

A spinning LiDAR measures its points over a sweep (~0.1 s at 10 Hz) while the vehicle
moves: at 10 m/s a point taken 0.05 s after the stamp is off by 0.5 m.  Given the
sensor's twist (linear m/s, angular rad/s, both in the sensor frame, constant over the
sweep) and each point's time relative to the stamp, :func:`deskew` moves every point into
the sensor frame at the stamp:

    p_stamp = Rot(w t) p_t + v t

(first order in the translation, exact in the rotation for a constant angular rate).
The per-point times come from the drivers' ``time`` / ``t`` / ``timestamp`` fields
(:mod:`integer_ros.io.pointcloud2` turns them into seconds relative to the stamp).
"""

from __future__ import annotations

import numpy as np

MAX_SWEEP_S = 1.0  # a |time| beyond this is no sweep: the field means something else


def _rotations(rotvecs: np.ndarray) -> np.ndarray:
    """Rodrigues: ``(N, 3)`` rotation vectors -> ``(N, 3, 3)`` matrices."""
    theta = np.linalg.norm(rotvecs, axis=1)
    small = theta < 1e-12
    k = rotvecs / np.where(small, 1.0, theta)[:, None]
    K = np.zeros((len(k), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(theta)[:, None, None], (1 - np.cos(theta))[:, None, None]
    return np.eye(3)[None] + s * K + c * (K @ K)


def deskew(points: np.ndarray, times: np.ndarray, linear: np.ndarray,
           angular: np.ndarray) -> np.ndarray:
    """``points`` (N, 3) measured at ``times`` (N,) s after the stamp -> the sensor frame
    at the stamp, for a sensor moving with the constant twist (``linear``, ``angular``).

    Returns float32 (N, 3); the input is returned unchanged (a copy) when the twist is
    zero, and a ValueError is raised when the lengths differ or a time is not finite or
    spans more than ``MAX_SWEEP_S``.
    """
    pts = np.asarray(points, dtype=np.float64)
    t = np.asarray(times, dtype=np.float64).reshape(-1)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(t) != len(pts):
        raise ValueError(f"deskew: points {pts.shape} and times {t.shape} do not match")
    if len(t) and (not np.isfinite(t).all() or np.abs(t).max() > MAX_SWEEP_S):
        raise ValueError(f"deskew: per-point times must be finite and within "
                         f"+-{MAX_SWEEP_S} s of the stamp")
    v = np.asarray(linear, dtype=np.float64).reshape(3)
    w = np.asarray(angular, dtype=np.float64).reshape(3)
    if not (v.any() or w.any()):
        return pts.astype(np.float32)
    R = _rotations(t[:, None] * w[None])
    out = np.einsum("nij,nj->ni", R, pts) + t[:, None] * v[None]
    return out.astype(np.float32)
