"""Scan-to-keyframe odometry as pure numpy: keyframe policy, chaining, covariance.

The register node feeds every registered scan through an :class:`OdometryTracker`;
nothing here knows about ROS, so the policy is unit-tested without a graph.

Frames: ``T_odom_sensor`` maps points of a scan's sensor frame into ``odom``, the sensor
frame of the first scan after start or reset. A registration gives ``T_kf_source``
(``T_target_source`` with the current keyframe as target).

What happens when a pair does not converge: its pose is not chained. The odometry holds
the last good pose and the failed scan becomes the new keyframe anchored at that held
pose, so the next scan is again registered to its neighbour. The motion between the last
good scan and the failed one is lost (the trajectory jumps by that much); the tracker
counts such breaks in ``breaks``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from integer_ros.geometry import invert

HUGE_VARIANCE = 1.0e6  # m^2 / rad^2: "do not trust this pose" (not-converged pairs)
# An inlier residual is taken as uniform in the inlier ball of radius r: per-axis variance
# r^2 / 5, averaged over n inliers. A rotation error of theta moves inliers at the typical
# keypoint distance by theta * LEVER_ARM_M. Both are heuristics chosen here, not the paper's.
LEVER_ARM_M = 10.0


def covariance_from_inliers(num_inliers: int, converged: bool,
                            inlier_threshold: float) -> np.ndarray:
    """6x6 pose covariance (x, y, z, roll, pitch, yaw) from the inlier count.

    A not-converged pair gets ``HUGE_VARIANCE`` on the diagonal.
    """
    if not converged or num_inliers < 3:
        return np.diag([HUGE_VARIANCE] * 6)
    var_t = inlier_threshold ** 2 / (5.0 * num_inliers)
    var_r = var_t / LEVER_ARM_M ** 2
    return np.diag([var_t] * 3 + [var_r] * 3)


def inliers_from_covariance(cov: np.ndarray, inlier_threshold: float) -> tuple[bool, int]:
    """Inverse of :func:`covariance_from_inliers`: (converged, num_inliers)."""
    var_t = float(np.asarray(cov).reshape(6, 6)[0, 0])
    if var_t >= HUGE_VARIANCE or var_t <= 0:
        return False, 0
    return True, int(round(inlier_threshold ** 2 / (5.0 * var_t)))


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Axis * angle (rad) of a rotation matrix."""
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = float(np.arccos(cos))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-9:
        return 0.5 * w  # first order: R ~ I + [w]x
    if np.pi - angle < 1e-6:  # near pi the antisymmetric part vanishes: use the diagonal
        axis = np.sqrt(np.clip((np.diag(R) + 1.0) / 2.0, 0.0, None))
        axis *= np.sign(w) + (w == 0)
        return angle * axis / np.linalg.norm(axis)
    return angle * w / (2.0 * np.sin(angle))


def twist_from_motion(T_prev_cur: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(linear m/s, angular rad/s) in the current frame from the motion over ``dt_s``."""
    if dt_s <= 0:
        return np.zeros(3), np.zeros(3)
    # velocity of the current frame, expressed in the current frame
    v_prev = T_prev_cur[:3, 3] / dt_s
    linear = T_prev_cur[:3, :3].T @ v_prev
    angular = rotation_vector(T_prev_cur[:3, :3]) / dt_s
    return linear, angular


@dataclass
class KeyframePolicy:
    """When a registered scan replaces the keyframe (both thresholds 0: always).

    Args:
        distance: metres from the keyframe that start a new keyframe (0: unused).
        time: seconds since the keyframe that start a new keyframe (0: unused).
    """

    distance: float = 0.0
    time: float = 0.0

    def is_new_keyframe(self, T_kf_source: np.ndarray, dt_s: float) -> bool:
        if self.distance <= 0 and self.time <= 0:
            return True
        if self.distance > 0 and np.linalg.norm(T_kf_source[:3, 3]) >= self.distance:
            return True
        return self.time > 0 and dt_s >= self.time


@dataclass
class Keyframe:
    """The target of the next registrations."""

    features: Any  # the scan's description (opaque here: Registrator.describe output)
    stamp_ns: int
    T_odom_sensor: np.ndarray  # (4, 4)
    cov: np.ndarray  # (6, 6) accumulated pose covariance at the keyframe


@dataclass
class TrackStep:
    """What one registered scan did to the odometry."""

    T_odom_sensor: np.ndarray | None  # None: not chained (pair not converged)
    cov: np.ndarray  # (6, 6) pose covariance of T_odom_sensor
    linear: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s, sensor frame
    angular: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad/s, sensor frame
    new_keyframe: bool = False
    dt_s: float = 0.0  # time since the previous chained scan (0: unknown)


class OdometryTracker:
    """Chains scan-to-keyframe registrations into ``T_odom_sensor``."""

    def __init__(self, policy: KeyframePolicy):
        self.policy = policy
        self.reset()

    def reset(self) -> None:
        """Forget everything: the next scan starts a new trajectory at the identity."""
        self.keyframe: Keyframe | None = None
        self.T_odom_sensor = np.eye(4)
        self.cov = np.zeros((6, 6))
        self.last_stamp_ns: int | None = None
        self.breaks = 0

    @property
    def started(self) -> bool:
        return self.keyframe is not None

    def start(self, features: Any, stamp_ns: int) -> TrackStep:
        """The first scan: it becomes the keyframe at the current (held or identity) pose."""
        self.keyframe = Keyframe(features, int(stamp_ns), self.T_odom_sensor.copy(),
                                 self.cov.copy())
        self.last_stamp_ns = int(stamp_ns)
        return TrackStep(self.T_odom_sensor.copy(), self.cov.copy(), new_keyframe=True)

    def update(self, features: Any, stamp_ns: int, T_kf_source: np.ndarray, converged: bool,
               cov: np.ndarray) -> TrackStep:
        """Chain one registration of the scan ``features`` onto the keyframe.

        Args:
            features: the source scan's description (kept when it becomes the keyframe).
            stamp_ns: the source scan's stamp.
            T_kf_source: the registration result, source into keyframe.
            converged: whether the registration is trusted.
            cov: (6, 6) covariance of ``T_kf_source``.
        """
        if self.keyframe is None:
            raise RuntimeError("OdometryTracker.update before start")
        kf = self.keyframe
        if not converged:
            # hold the last good pose; re-anchor on this scan (see module doc)
            self.breaks += 1
            self.keyframe = Keyframe(features, int(stamp_ns), self.T_odom_sensor.copy(),
                                     self.cov.copy())
            self.last_stamp_ns = None  # the next twist would span the break: unknown
            return TrackStep(None, self.cov.copy(), new_keyframe=True)
        T_odom_source = kf.T_odom_sensor @ T_kf_source
        cov_source = kf.cov + cov  # first order: ignores the rotation of the frames
        linear, angular, dt = np.zeros(3), np.zeros(3), 0.0
        if self.last_stamp_ns is not None:
            dt = (int(stamp_ns) - self.last_stamp_ns) * 1e-9
            linear, angular = twist_from_motion(invert(self.T_odom_sensor) @ T_odom_source, dt)
        self.T_odom_sensor, self.cov = T_odom_source, cov_source
        self.last_stamp_ns = int(stamp_ns)
        new_kf = self.policy.is_new_keyframe(T_kf_source, (int(stamp_ns) - kf.stamp_ns) * 1e-9)
        if new_kf:
            self.keyframe = Keyframe(features, int(stamp_ns), T_odom_source.copy(),
                                     cov_source.copy())
        return TrackStep(T_odom_source.copy(), cov_source.copy(), linear, angular, new_kf,
                         max(dt, 0.0))
