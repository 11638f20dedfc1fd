"""The road's centre line: the driven path on the ground, resampled by arc length.

Scene objects are placed in road coordinates ``(s, d)``: ``s`` metres along the line,
``d`` metres to its left (negative: right).  Distances to the *whole* line (not just the
local segment) keep objects off the road where the drive loops back or crosses itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from integer_ros.errors import SimulationError


@dataclass
class Centerline:
    """Ground polyline sampled every ``step`` metres.

    Attributes:
        points: ``(M, 3)`` ground points (x, y, z) in the world frame.
        s: ``(M,)`` arc length of each point.
        tangent: ``(M, 2)`` unit driving direction in the xy plane.
        normal: ``(M, 2)`` unit left normal in the xy plane.
    """

    points: np.ndarray
    s: np.ndarray
    tangent: np.ndarray
    normal: np.ndarray
    _index: object = None

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def heading(self, idx: np.ndarray) -> np.ndarray:
        """Yaw (rad) of the line at sample indices."""
        return np.arctan2(self.tangent[idx, 1], self.tangent[idx, 0])

    def index_at(self, s: np.ndarray | float) -> np.ndarray:
        """Nearest sample index for arc length(s)."""
        step = self.s[1] - self.s[0]
        return np.clip(np.rint(np.asarray(s) / step).astype(np.int64), 0, len(self.s) - 1)

    def to_world(self, s: np.ndarray | float, d: np.ndarray | float) -> np.ndarray:
        """``(K, 2)`` world xy of road coordinates (nearest sample, no interpolation)."""
        i = np.atleast_1d(self.index_at(s))
        return self.points[i, :2] + self.normal[i] * np.atleast_1d(d)[:, None]

    def nearest(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance in xy to the closest sample, and its index, for ``(K, 2)`` points."""
        import open3d.core as o3c

        if self._index is None:
            pts = np.c_[self.points[:, :2], np.zeros(len(self.points))].astype(np.float32)
            nns = o3c.nns.NearestNeighborSearch(o3c.Tensor(pts))
            nns.knn_index()
            self._index = nns
        q = np.c_[np.asarray(xy, np.float32).reshape(-1, 2), np.zeros(len(xy), np.float32)]
        idx, d2 = self._index.knn_search(o3c.Tensor(q.astype(np.float32)), 1)
        return np.sqrt(d2.numpy()[:, 0].astype(np.float64)), idx.numpy()[:, 0].astype(np.int64)


def centerline_from_path(path: np.ndarray, mount_height: float,
                         step: float = 1.0) -> Centerline:
    """Ground centre line under a polyline of sensor positions.

    Args:
        path: ``(M, 3)`` sensor positions in driving order (stops and jitter are fine).
        mount_height: sensor height above the road.
        step: resampling distance (m).
    """
    ground = np.asarray(path, np.float64) - [0.0, 0.0, mount_height]
    seg = np.linalg.norm(np.diff(ground[:, :2], axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-3])  # a parked car repeats its pose
    ground = ground[keep]
    s_in = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ground[:, :2], axis=0),
                                                           axis=1))])
    if len(ground) < 2 or s_in[-1] < 5 * step:
        raise SimulationError("trajectory too short to lay out a scene (need > 5 m)")
    s = np.arange(0.0, s_in[-1], step)
    pts = np.stack([np.interp(s, s_in, ground[:, k]) for k in range(3)], axis=1)
    pts = _smooth(pts, 5)  # GPS/INS wiggles would bend facades
    tangent = np.gradient(pts[:, :2], axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    return Centerline(points=pts, s=s, tangent=tangent, normal=normal)


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
    """Moving average along axis 0 with edge padding, same shape."""
    pad = width // 2
    xp = np.pad(x, ((pad, pad), (0, 0)), mode="edge")
    kernel = np.ones(width) / width
    return np.stack([np.convolve(xp[:, k], kernel, mode="valid") for k in range(x.shape[1])],
                    axis=1)


@dataclass
class RoadNetwork:
    """The driven road plus side streets; distances are to the nearest of them all."""

    lines: list[Centerline]

    def nearest(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(K,)`` xy distance to the closest road centre line, and that line's height."""
        best_d, best_z = None, None
        for line in self.lines:
            d, idx = line.nearest(xy)
            z = line.points[idx, 2]
            if best_d is None:
                best_d, best_z = d, z
            else:
                closer = d < best_d
                best_d = np.where(closer, d, best_d)
                best_z = np.where(closer, z, best_z)
        return best_d, best_z


def side_streets(line: Centerline, rng: np.random.Generator, spacing: float,
                 length: float) -> list[Centerline]:
    """Straight streets branching off the drive roughly at right angles.

    Junctions are what make a stretch of road recognisable (and are where KITTI scans
    see far along open ground); about a third of them cross the road.

    Args:
        line: the driven centre line.
        spacing: mean distance between junctions along the drive (0: none).
        length: how far each side street runs from the junction.
    """
    if spacing <= 0:
        return []
    out = []
    s = rng.uniform(0.2, 1.0) * spacing
    while s < line.length - 20.0:
        i = int(line.index_at(s))
        sides = [1, -1] if rng.random() < 0.35 else [int(rng.choice([-1, 1]))]
        for side in sides:
            ang = side * np.radians(90.0 + rng.normal(0.0, 12.0))
            c, sn = np.cos(ang), np.sin(ang)
            t = line.tangent[i]
            direction = np.array([c * t[0] - sn * t[1], sn * t[0] + c * t[1]])
            steps = np.arange(0.0, length, 1.0)[:, None]
            pts = np.c_[line.points[i, :2] + steps * direction,
                        np.full(len(steps), line.points[i, 2])]
            out.append(centerline_from_path(pts, 0.0))
        s += spacing * rng.uniform(0.6, 1.4)
    return out
