"""The register node's frames (REP 105): the sensor's odometry as the base frame's.

No rclpy here.  The registration works in the sensor frame: relative poses stay
``T_target_source`` of the sensor.  With ``node.base_frame`` and the extrinsic
``node.base_T_sensor`` (the sensor's pose in the base frame, B), the odometry and the TF
are of the base:

- ``odom`` is the base's pose at the first scan, so ``T_odom_base = B T_odom_sensor B^-1``
  (``T_odom_sensor``: the sensor's pose in the sensor's first pose);
- the twist is the base's, in the base frame, from the same motion the sensor's twist
  came from (:func:`~integer_ros.registration.odometry.twist_from_motion` of
  ``B M B^-1``); its covariance moves with the adjoint ``v_b = R_B (v_s + w_s x p)``,
  ``w_b = R_B w_s`` (``p``: the base origin in the sensor frame).
"""

from __future__ import annotations

import numpy as np

from integer_ros.geometry import invert, make_transform, rotation_about_axis
from integer_ros.registration.odometry import twist_from_motion


def transform_from_xyz_rpy(values) -> np.ndarray:
    """``[x, y, z, roll, pitch, yaw]`` (m, rad; fixed axes X, Y, Z as in ROS) -> 4x4."""
    x, y, z, roll, pitch, yaw = (float(v) for v in values)
    R = (rotation_about_axis([0, 0, 1], yaw) @ rotation_about_axis([0, 1, 0], pitch)
         @ rotation_about_axis([1, 0, 0], roll))
    return make_transform(R, [x, y, z])


class StaticTree:
    """The static transforms heard on ``/tf_static``, and the chain between two frames.

    ``add(parent, child, T_parent_child)`` keeps the newest transform of each child (a
    frame has one parent in TF); :meth:`lookup` composes the chain from ``target`` down
    to ``source``, through any number of intermediate frames (``base_link -> mount ->
    lidar``), or gives None while a link is missing.
    """

    def __init__(self) -> None:
        self._parent: dict[str, tuple[str, np.ndarray]] = {}

    def add(self, parent: str, child: str, T_parent_child: np.ndarray) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")
        if parent and child and parent != child:
            self._parent[child] = (parent, np.asarray(T_parent_child, dtype=np.float64))

    def _to_root(self, frame: str) -> list[tuple[str, np.ndarray]]:
        """``[(frame, T_frame_frame), (parent, T_parent_frame), ...]`` up to the root."""
        chain, T, seen = [(frame, np.eye(4))], np.eye(4), {frame}
        while frame in self._parent:
            frame, T_pc = self._parent[frame]
            if frame in seen:  # a loop in what was heard: no answer through it
                break
            seen.add(frame)
            T = T_pc @ T
            chain.append((frame, T))
        return chain

    def lookup(self, target: str, source: str) -> np.ndarray | None:
        """``T_target_source`` through the common ancestor, or None (not connected)."""
        target, source = target.lstrip("/"), source.lstrip("/")
        up_source = dict(self._to_root(source))  # frame -> T_frame_source
        for frame, T_frame_target in self._to_root(target):
            if frame in up_source:
                return invert(T_frame_target) @ up_source[frame]
        return None


def _skew(p: np.ndarray) -> np.ndarray:
    return np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])


class BaseFrame:
    """Maps the sensor's odometry (pose, covariance, twist) to the base frame's."""

    def __init__(self, base_T_sensor: np.ndarray):
        self.B = np.asarray(base_T_sensor, dtype=np.float64)
        self.B_inv = invert(self.B)
        R, p = self.B[:3, :3], self.B_inv[:3, 3]  # p: the base origin in the sensor frame
        # d(v_b, w_b) / d(v_s, w_s): the adjoint that also moves the covariances
        self.J = np.block([[R, -R @ _skew(p)], [np.zeros((3, 3)), R]])
        self._p = p

    @property
    def identity(self) -> bool:
        return bool(np.allclose(self.B, np.eye(4)))

    def pose(self, T_odom_sensor: np.ndarray) -> np.ndarray:
        return self.B @ T_odom_sensor @ self.B_inv

    def twist(self, linear: np.ndarray, angular: np.ndarray,
              dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The base's twist over the ``dt_s`` the sensor's (``linear``, ``angular``) spans."""
        v, w = np.asarray(linear, dtype=np.float64), np.asarray(angular, dtype=np.float64)
        if dt_s <= 0:  # no motion known: the instantaneous map
            R = self.B[:3, :3]
            return R @ (v + np.cross(w, self._p)), R @ w
        angle = float(np.linalg.norm(w)) * dt_s
        R_s = rotation_about_axis(w / np.linalg.norm(w), angle) if angle > 0 else np.eye(3)
        M_sensor = make_transform(R_s, R_s @ v * dt_s)  # inverts twist_from_motion
        return twist_from_motion(self.B @ M_sensor @ self.B_inv, dt_s)

    def covariance(self, cov: np.ndarray | None) -> np.ndarray | None:
        return None if cov is None else self.J @ cov @ self.J.T
