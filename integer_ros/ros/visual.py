"""What the register node shows in RViz: the scan and a local map, both in ``odom``.

No rclpy here.  Built only while someone subscribes (the node asks), voxelised so that a
display stays light: one point per ``voxel_size`` cell.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from integer_ros.geometry import transform_points
from integer_ros.registration.preprocess import voxel_downsample


def registered_cloud(T_odom_sensor: np.ndarray, points: np.ndarray,
                     voxel_size: float) -> np.ndarray:
    """The scan's points in ``odom``, one per voxel."""
    down, _ = voxel_downsample(np.asarray(points, dtype=np.float32), voxel_size)
    return transform_points(T_odom_sensor, down).astype(np.float32)


class LocalMap:
    """The last ``max_scans`` registered scans (in ``odom``), merged on one voxel grid."""

    def __init__(self, voxel_size: float, max_scans: int):
        self.voxel_size = voxel_size
        self._scans: deque[np.ndarray] = deque(maxlen=max_scans)

    def add(self, points_odom: np.ndarray) -> None:
        self._scans.append(np.asarray(points_odom, dtype=np.float32))

    def points(self) -> np.ndarray:
        if not self._scans:
            return np.zeros((0, 3), np.float32)
        merged, _ = voxel_downsample(np.concatenate(list(self._scans)), self.voxel_size)
        return merged

    def clear(self) -> None:
        self._scans.clear()

    def __len__(self) -> int:
        return len(self._scans)
