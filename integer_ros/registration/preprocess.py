"""Scan preprocessing: range cropping, a point cap and voxel downsampling (numpy).

The node's crop runs in one compiled pass where numba imports (:func:`prepare_points`):
``np.linalg.norm`` over the ``(N, 3)`` view of a KITTI scan's ``(N, 4)`` rows, the mask
and its copy took 8-18 ms of a scan; the pass takes well under 1 ms, same points.
"""

from __future__ import annotations

import numpy as np

from integer_ros.errors import CloudFormatError

try:  # numpy's masks below give the same points without numba
    import numba

    @numba.njit(cache=True, nogil=True)
    def _crop_copy(points: np.ndarray, lo: np.float32, hi: np.float32, out: np.ndarray) -> int:
        """Rows of ``points`` with ``lo <= ||p|| <= hi`` (finite) into ``out``; how many.
        The norm is float32 in numpy's order, the bounds float32 as numpy compares them."""
        n = 0
        for i in range(points.shape[0]):
            x = points[i, 0]
            y = points[i, 1]
            z = points[i, 2]
            r = np.sqrt(x * x + y * y + z * z)
            if np.isfinite(r) and r >= lo and r <= hi:
                out[n, 0] = x
                out[n, 1] = y
                out[n, 2] = z
                n += 1
        return n
except ImportError:  # pragma: no cover - numba is a pinned dependency
    _crop_copy = None


def finite_mask(points: np.ndarray) -> np.ndarray:
    """Rows whose three coordinates are finite."""
    return np.isfinite(points).all(axis=1)


def crop_range(points: np.ndarray, min_range: float, max_range: float) -> np.ndarray:
    """Boolean mask of points with min_range <= ||p|| <= max_range (and finite)."""
    r = np.linalg.norm(points, axis=1)
    return np.isfinite(r) & (r >= min_range) & (r <= max_range)


def cap_points(n: int, max_points: int, seed: int = 0) -> np.ndarray:
    """Indices of at most ``max_points`` of ``n`` points, a seeded random subset, sorted."""
    if n <= max_points:
        return np.arange(n)
    rng = np.random.default_rng(seed)
    return np.sort(rng.choice(n, size=max_points, replace=False))


def voxel_key(q: np.ndarray) -> np.ndarray | None:
    """One int64 key per row of integer voxel coordinates ``q`` ``(N, 3)``, ordered as the
    rows are lexicographically (mixed radix over the occupied box); None when the box
    exceeds 2**62 cells.  Sorting the keys is several times faster than sorting rows."""
    lo = q.min(0)
    size = q.max(0) - lo + 1
    if float(np.prod(size.astype(np.float64))) >= 2.0**62:
        return None
    u = q - lo
    return (u[:, 0] * size[1] + u[:, 1]) * size[2] + u[:, 2]


def voxelize(points: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quantise points onto a grid.

    Args:
        points: ``(N, 3)`` float array.
        voxel_size: grid spacing in metres.

    Returns:
        coords: ``(M, 3) int64`` unique voxel indices, sorted lexicographically.
        first: ``(M,)`` index of one representative input point per voxel (the first).
        inverse: ``(N,)`` voxel row of each input point.
    """
    if points.ndim != 2 or points.shape[1] != 3:
        raise CloudFormatError(f"expected (N, 3) points, got shape {points.shape}")
    if voxel_size <= 0:
        raise ValueError("voxel_size must be > 0")
    q = np.floor(points / voxel_size).astype(np.int64)
    if len(q) == 0:
        return q.reshape(0, 3), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    key = voxel_key(q)
    if key is None:  # a box of > 2**62 voxels: the (slow) row-wise unique
        coords, first, inverse = np.unique(q, axis=0, return_index=True, return_inverse=True)
        return coords, first, inverse.reshape(-1)
    # stable (first occurrence); measured 63 -> 11 ms on a 124k-point KITTI scan at 0.15 m
    _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    return q[first], first, inverse.reshape(-1)


def voxel_downsample(points: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """One point per occupied voxel (the first one seen, so real measured points).

    Returns:
        down: ``(M, 3)`` points of the input dtype.
        index: ``(M,)`` their indices into ``points``.
    """
    if len(points) == 0:
        return points.reshape(0, 3), np.zeros(0, dtype=np.int64)
    _, first, _ = voxelize(points, voxel_size)
    first = np.sort(first)
    return points[first], first


def warm_up() -> None:
    """Compile (or load from the disk cache) the crop for the layouts a scan comes in:
    contiguous ``(N, 3)`` rows and the ``(N, 3)`` view of wider rows (x, y, z, intensity)."""
    rows = np.zeros((4, 4), np.float32)
    rows[:, 0] = 5.0
    prepare_points(rows[:, :3].copy(), 1.0, 10.0, 10)
    prepare_points(rows[:, :3], 1.0, 10.0, 10)


def prepare_points(points: np.ndarray, min_range: float, max_range: float,
                   max_points: int, seed: int = 0) -> np.ndarray:
    """Finite, range-cropped, capped ``(N, 3) float32`` copy of ``points``."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    if _crop_copy is not None:
        out = np.empty_like(pts, order="C")
        pts = out[:_crop_copy(pts, np.float32(min_range), np.float32(max_range), out)]
    else:
        pts = pts[crop_range(pts, min_range, max_range)]
    if len(pts) <= max_points:
        return pts
    return pts[cap_points(len(pts), max_points, seed)]
