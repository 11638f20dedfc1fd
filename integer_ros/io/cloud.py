"""The one in-memory point cloud type: points plus optional per-point attributes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from integer_ros.errors import CloudFormatError


def _attribute(name: str, values: np.ndarray | None, dtype: type, n: int) -> np.ndarray | None:
    """``values`` as a 1-D array of ``dtype`` with ``n`` entries, or None."""
    if values is None:
        return None
    arr = np.asarray(values, dtype=dtype).reshape(-1)
    if len(arr) != n:
        raise CloudFormatError(f"Cloud.{name} has {len(arr)} values for {n} points")
    return arr


@dataclass
class Cloud:
    """A LiDAR scan in its sensor frame.

    Attributes:
        points: ``(N, 3) float32`` x, y, z in metres.
        intensity: ``(N,) float32`` as the sensor reports it (not normalised), or None.
        ring: ``(N,) uint16`` laser/beam index, or None.
        time: ``(N,) float32`` seconds relative to ``stamp_ns``, or None.
        frame_id: the sensor frame (``header.frame_id``).
        stamp_ns: acquisition time in nanoseconds (``header.stamp``).
    """

    points: np.ndarray
    intensity: np.ndarray | None = None
    ring: np.ndarray | None = None
    time: np.ndarray | None = None
    frame_id: str = ""
    stamp_ns: int = 0

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float32)
        if pts.ndim != 2 or pts.shape[1] != 3:
            if pts.size == 0:
                pts = pts.reshape(0, 3)
            else:
                raise CloudFormatError(f"Cloud.points must be (N, 3), got shape {pts.shape}")
        self.points = pts  # (N, 3)
        n = len(pts)
        self.intensity = _attribute("intensity", self.intensity, np.float32, n)
        self.ring = _attribute("ring", self.ring, np.uint16, n)
        self.time = _attribute("time", self.time, np.float32, n)
        self.stamp_ns = int(self.stamp_ns)

    def __len__(self) -> int:
        return len(self.points)

    def select(self, mask_or_idx: np.ndarray) -> Cloud:
        """A new Cloud with the points picked by a boolean mask or an index array."""
        sel = np.asarray(mask_or_idx)
        if sel.dtype == bool and sel.shape != (len(self),):
            raise CloudFormatError(f"select: mask has shape {sel.shape}, cloud has {len(self)} "
                                   "points")

        def pick(arr: np.ndarray | None) -> np.ndarray | None:
            return None if arr is None else arr[sel]

        return Cloud(points=self.points[sel], intensity=pick(self.intensity),
                     ring=pick(self.ring), time=pick(self.time),
                     frame_id=self.frame_id, stamp_ns=self.stamp_ns)
