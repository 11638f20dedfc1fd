"""Sparse voxel tensors: coordinates, hashing, the kernel-map cache and voxelisation.

See :mod:`integer_ros.model.sparse.conv` for the convolution semantics. Coordinates are int64
``[batch, x, y, z]`` at one U-Net level; :class:`CoordIndex` hashes them to int64 keys
(sort + ``searchsorted``, device agnostic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from itertools import product
from typing import Callable, Sequence

import numpy as np
import torch

from integer_ros.errors import CloudFormatError
from integer_ros.model.sparse import kernels
from integer_ros.registration.preprocess import voxel_key

# Queries built from a level's own coordinates stay inside its key box when they move at
# most this many cells, so they need no bounds check (kernels up to 13 are allowed).
_MARGIN = 8

ALGORITHMS = ("auto", "pairs", "table")


class KernelCache:
    """Kernel maps of one forward pass, keyed by ``(level, kernel_size, kind)``.

    Args:
        algorithm: ``"pairs"``, ``"table"`` or ``"auto"`` (pairs on CPU, table elsewhere).
        maps: who builds the maps of CPU tensors: ``"numba"`` (compiled,
            :mod:`~integer_ros.model.sparse.kernels`) or ``"torch"`` (the PyTorch
            builders, which also serve every other device); ``None`` takes
            :func:`~integer_ros.model.sparse.kernels.default_backend`.  Both give the
            same maps.
    """

    def __init__(self, algorithm: str = "auto", maps: str | None = None) -> None:
        if algorithm not in ALGORITHMS:
            raise ValueError(f"algorithm '{algorithm}': use one of {', '.join(ALGORITHMS)}")
        self.algorithm = algorithm
        self.maps = kernels.check_backend(maps or kernels.default_backend())
        self._maps: dict[tuple, object] = {}

    def use_pairs(self, device: torch.device) -> bool:
        """Whether convs on ``device`` run tap by tap over row pairs."""
        if self.algorithm == "auto":
            return device.type == "cpu"
        return self.algorithm == "pairs"

    def get(self, key: tuple, build: Callable[[], object]) -> object:
        """Return the entry for ``key``, building it on first use."""
        if key not in self._maps:
            self._maps[key] = build()
        return self._maps[key]

    def peek(self, key: tuple) -> object | None:
        """The entry for ``key`` if it was built, else None (builds nothing)."""
        return self._maps.get(key)

    def keys(self) -> list[tuple]:
        """Keys present, for diagnostics and tests."""
        return list(self._maps)


@dataclass(eq=False)
class SparseTensor:
    """Features on occupied voxels.

    Attributes:
        feats: ``(M, C)`` float features.
        coords: ``(M, 4)`` int64 ``[batch, x, y, z]`` in grid units of ``level``.
        level: the voxel is ``2**level`` input voxels wide.
        cache: kernel maps shared by all tensors of one forward pass.  Tensors sharing a
            cache must have the same coordinates at a given level.
    """

    feats: torch.Tensor
    coords: torch.Tensor
    level: int = 0
    cache: KernelCache = field(default_factory=KernelCache)

    def replace(self, feats: torch.Tensor) -> "SparseTensor":
        """Same voxels, new features."""
        if feats.shape[0] != self.coords.shape[0]:
            raise ValueError(f"{feats.shape[0]} feature rows for {self.coords.shape[0]} voxels")
        return SparseTensor(feats, self.coords, self.level, self.cache)

    def __len__(self) -> int:
        return self.coords.shape[0]


# --------------------------------------------------------------------------- hashing

class CoordIndex:
    """Sorted int64 keys of a coordinate set, for vectorised lookups.

    The key is the row-major index of ``coords - lo`` in the box ``[lo, hi]`` widened by
    ``_MARGIN`` cells per spatial axis, so a small offset is a constant key delta.
    """

    def __init__(self, coords: torch.Tensor) -> None:
        if len(coords) == 0:
            coords = torch.zeros(1, 4, dtype=torch.int64, device=coords.device)
            self._empty = True
        else:
            self._empty = False
        margin = torch.tensor([0, _MARGIN, _MARGIN, _MARGIN], device=coords.device)
        self.lo = coords.min(0).values - margin  # (4,)
        self.hi = coords.max(0).values + margin  # (4,)
        size = (self.hi - self.lo + 1).tolist()
        if math.prod(size) >= 2**62:
            raise CloudFormatError(f"cloud extent of {size} cells is too large to index")
        # row-major strides of [b, x, y, z]
        self._strides = torch.tensor([size[1] * size[2] * size[3], size[2] * size[3],
                                      size[3], 1], dtype=torch.int64, device=coords.device)
        self.keys, self.order = torch.sort(self.encode(coords))  # (M,), (M,)

    def encode(self, coords: torch.Tensor) -> torch.Tensor:
        """Keys of ``(..., 4)`` coordinates that lie inside the box."""
        return ((coords - self.lo) * self._strides).sum(-1)

    def find_keys(self, keys: torch.Tensor) -> torch.Tensor:
        """Row of each key (any shape), or -1 when the voxel is not in the set."""
        if self._empty:
            return torch.full_like(keys, -1)
        pos = torch.searchsorted(self.keys, keys).clamp_(max=len(self.keys) - 1)
        return torch.where(self.keys[pos] == keys, self.order[pos], -1)

    def cube_hits(self, base: torch.Tensor, radius: int, half: bool = False
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Every occupied offset of ``[-r, r]^3`` around keys ``base`` ``(M,)``.

        Neighbours along z have consecutive keys, so each ``(dx, dy)`` column is one key
        range ``[start, start + k)``: two searches per column give its first and last
        hit, and only the hits (about a third of the cube on LiDAR scans) are
        enumerated, never the empty slots.  ``half`` keeps the offsets before the centre
        (the first ``k**3 // 2`` of :func:`kernel_offsets`): the centre column is cut to
        ``[start, start + r)``.

        Returns:
            rows ``(H,)`` into ``base``, taps ``(H,)`` in :func:`kernel_offsets` order and
            found ``(H,)`` rows of this index, all int64, ordered by (column, row, tap);
            each ``(row, tap)`` occurs at most once.
        """
        k = 2 * radius + 1
        dev = base.device
        span = torch.arange(-radius, radius + 1, device=dev)
        cols = torch.cartesian_prod(span, span)  # (k*k, 2), x slowest
        if half:
            cols = cols[: k * k // 2 + 1]  # up to and with the centre column
        ncol, m = len(cols), len(base)
        if self._empty or m == 0:
            none = torch.zeros(0, dtype=torch.int64, device=dev)
            return none, none.clone(), none.clone()
        width = torch.full((ncol, 1), k, dtype=torch.int64, device=dev)
        if half:
            width[-1] = radius  # the centre column stops below the centre
        # column-major (C, M): each column's queries are as sorted as base
        start = ((cols * self._strides[1:3]).sum(-1) - radius)[:, None] + base[None, :]
        lo = _search(self.keys, start)  # first key >= start
        count = (_search(self.keys, start + width) - lo).view(-1)  # (C*M,)
        h = int(count.sum())
        before = torch.cumsum(count, 0) - count  # hits of the earlier (column, row)s
        at = torch.arange(h, device=dev) + torch.repeat_interleave(
            lo.view(-1) - before, count, output_size=h)  # (H,) positions in self.keys
        # tap = column * k + dz, and dz = key - start
        tap0 = (torch.arange(ncol, device=dev) * k)[:, None] - start  # (C, M)
        taps = torch.repeat_interleave(tap0.view(-1), count, output_size=h) + self.keys[at]
        rows = torch.repeat_interleave(torch.arange(m, device=dev).repeat(ncol), count,
                                       output_size=h)
        return rows, taps, self.order[at]

    def find_cube(self, base: torch.Tensor, radius: int, half: bool = False) -> torch.Tensor:
        """Rows at the offsets ``[-r, r]^3`` around keys ``base`` ``(M,)``, -1 where empty.

        Columns are in :func:`kernel_offsets` order; ``half`` keeps only the first
        ``k**3 // 2`` (see :meth:`cube_hits`).
        """
        k = 2 * radius + 1
        width = k**3 // 2 if half else k**3
        rows, taps, found = self.cube_hits(base, radius, half)
        return hits_table(rows, taps, found, len(base), width, -1)

    def find(self, coords: torch.Tensor) -> torch.Tensor:
        """Row of each ``(..., 4)`` coordinate (anywhere), or -1."""
        inside = ((coords >= self.lo) & (coords <= self.hi)).all(-1)
        rows = self.find_keys(self.encode(torch.minimum(torch.maximum(coords, self.lo),
                                                        self.hi)))
        return torch.where(inside, rows, -1)


def _search(keys: torch.Tensor, queries: torch.Tensor) -> torch.Tensor:
    """``torch.searchsorted(keys, queries)`` (left side), rows of ``queries`` sorted.

    On the CPU numpy's binary search starts from the previous answer when the queries
    rise, about 30 % faster on these sorted rows than torch's.
    """
    if keys.device.type != "cpu":
        return torch.searchsorted(keys, queries)
    return torch.from_numpy(np.searchsorted(keys.numpy(), queries.numpy()))


def kernel_offsets(kernel_size: int, device: torch.device | str = "cpu") -> torch.Tensor:
    """``(k**3, 3)`` int64 offsets ``-(k//2)..k//2``, x slowest (dense weight order)."""
    r = kernel_size // 2
    rng = range(-r, r + 1)
    return torch.tensor(list(product(rng, rng, rng)), dtype=torch.int64, device=device)


def hits_table(rows: torch.Tensor, taps: torch.Tensor, found: torch.Tensor, m: int,
               width: int, fill: int) -> torch.Tensor:
    """``(m, width)`` int64 table with ``found`` at ``(rows, taps)`` and ``fill`` elsewhere."""
    table = torch.full((m * width,), fill, dtype=torch.int64, device=rows.device)
    table[rows * width + taps] = found  # 1-D index: the fast path of index_put
    return table.view(m, width)


def _check_kernel(kernel_size: int) -> None:
    if kernel_size % 2 != 1 or not 1 <= kernel_size <= 2 * (_MARGIN - 2) + 1:
        raise ValueError(f"kernel_size must be odd and <= {2 * (_MARGIN - 2) + 1}, "
                         f"got {kernel_size}")


def coord_index(x: SparseTensor) -> CoordIndex:
    """The cached :class:`CoordIndex` of ``x``'s level."""
    return x.cache.get((x.level, 0, "index"), lambda: CoordIndex(x.coords))  # type: ignore



@dataclass
class VoxelBatch:
    """A batch of clouds on the input grid, and how to read per-cloud results back.

    Attributes:
        tensor: level-0 :class:`SparseTensor`, ones as features, rows grouped by cloud.
        keypoints: per cloud ``(M_i, 3) float32``, one real point per voxel (the first).
        point_index: per cloud ``(M_i,)`` index of that point in the input cloud.
        offsets: ``(B + 1,)`` rows of cloud ``i`` are ``offsets[i]:offsets[i + 1]``.
    """

    tensor: SparseTensor
    keypoints: list[np.ndarray]
    point_index: list[np.ndarray]
    offsets: np.ndarray

    def split(self, feats: torch.Tensor) -> list[torch.Tensor]:
        """Per-cloud ``(M_i, C)`` views of level-0 features ``(M, C)``."""
        return [feats[a:b] for a, b in zip(self.offsets[:-1], self.offsets[1:])]


def voxelize_fast(points: np.ndarray, voxel_size: float, backend: str | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Same voxels and representatives as :func:`integer_ros.registration.preprocess.voxelize`.

    Works on one int64 key per point instead of rows, which is several times faster;
    ``backend`` ``"numba"`` (default where importable) hashes the keys and sorts only
    the unique ones, ``"torch"`` sorts them all with ``np.unique``.

    Returns:
        coords: ``(M, 3) int64`` unique voxels, lexicographic order.
        first: ``(M,)`` index of the first input point of each voxel.
    """
    if points.ndim != 2 or points.shape[1] != 3:
        raise CloudFormatError(f"expected (N, 3) points, got shape {points.shape}")
    if not np.isfinite(points).all():
        raise CloudFormatError("points contain NaN or inf; filter them first")
    if len(points) == 0:
        return np.zeros((0, 3), np.int64), np.zeros(0, np.int64)
    q = np.floor(points / voxel_size).astype(np.int64)  # same expression as voxelize()
    compiled = kernels.check_backend(backend or kernels.default_backend()) == "numba"
    key = kernels.voxel_key(q) if compiled else voxel_key(q)
    if key is None:
        size = q.max(0) - q.min(0) + 1
        raise CloudFormatError(f"cloud extent of {size.tolist()} voxels is too large")
    if compiled:
        _, first = kernels.first_of_each_key(key)
    else:
        _, first = np.unique(key, return_index=True)  # stable: first occurrence
    return q[first], first


def from_points(points_list: Sequence[np.ndarray], voxel_size: float,
                device: torch.device | str = "cpu", in_channels: int = 1,
                algorithm: str = "auto", maps: str | None = None) -> VoxelBatch:
    """Voxelise clouds into one batched level-0 tensor with ones as features.

    Args:
        points_list: ``B`` arrays ``(N_i, 3)``.
        voxel_size: input grid spacing in metres.
        device: where the tensor lives.
        in_channels: width of the ones feature.
        algorithm: conv execution of this pass (:class:`KernelCache`).
        maps: who voxelises and builds the kernel maps (:class:`KernelCache`).

    Raises:
        CloudFormatError: a cloud is not ``(N, 3)`` or not finite.
    """
    if voxel_size <= 0:
        raise ValueError("voxel_size must be > 0")
    cache = KernelCache(algorithm, maps)
    coords, keypoints, point_index, counts = [], [], [], [0]
    for b, pts in enumerate(points_list):
        pts = np.asarray(pts)
        vox, first = voxelize_fast(pts, voxel_size, cache.maps)
        coords.append(np.concatenate([np.full((len(vox), 1), b, np.int64), vox], axis=1))
        keypoints.append(pts[first].astype(np.float32, copy=False))
        point_index.append(first)
        counts.append(len(vox))
    all_coords = np.concatenate(coords) if coords else np.zeros((0, 4), np.int64)
    coords_t = torch.from_numpy(all_coords).to(device)  # (M, 4), sorted by (b, x, y, z)
    feats = torch.ones(len(coords_t), in_channels, device=device)
    return VoxelBatch(SparseTensor(feats, coords_t, cache=cache),
                      keypoints, point_index,
                      np.cumsum(counts))
