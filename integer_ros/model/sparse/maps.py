"""Kernel maps of the sparse convolutions: neighbour tables and (input, output) pairs.

Maps depend only on coordinates and are cached per level in the tensor's
:class:`~integer_ros.model.sparse.tensor.KernelCache`.  Everything starts from *hits*, the
occupied offsets found by :meth:`~integer_ros.model.sparse.tensor.CoordIndex.cube_hits` as
three flat int64 tensors ``(rows, taps, found)``; tables are one scatter of them, pairs
one sort by ``(tap, row)``.  Three shortcuts keep the searches few:

- stride 1 searches only the first half of the offsets (``offsets[K - 1 - t] ==
  -offsets[t]``; the other half is the mirror);
- a kernel's half hits are read off a larger kernel's at the same level when that one
  exists (the k5 first conv, then the k3 blocks of level 0);
- the pairs of a transposed conv onto the encoder skip are the stride-2 conv's pairs of
  that skip, turned around, so the transposed conv searches nothing.

The pair lists are the same, in the same order, as a dense per-tap lookup would give (per
tap, output rows ascending), so the convs sum in the same order as before this design.

CPU tensors whose cache says ``maps="numba"`` (the default) build all of this in compiled
code instead (:mod:`~integer_ros.model.sparse.kernels`): the same tables, pairs and CSR
sums, entry for entry, several times faster.  The PyTorch builders serve the other
devices, levels whose coordinates are not in lexicographic order, and the tests as the
reference.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from itertools import product
from typing import Sequence

import numpy as np
import torch

from integer_ros.errors import CloudFormatError
from integer_ros.model.sparse import kernels
from integer_ros.model.sparse.tensor import (
    _MARGIN,
    SparseTensor,
    _check_kernel,
    coord_index,
    hits_table,
)


class Pairs(list):
    """One entry per kernel tap with at least one pair: ``(tap, input rows, output rows)``.

    A plain list of those tuples that also builds, once, the sum a pair conv needs:
    :meth:`output_sum` is a sparse CSR matrix of ones that adds the stacked per-pair
    products of all taps into their output rows in one sparse-dense product.  At 2
    threads that is ~5x faster than one ``index_add_`` per tap (a serial
    scatter; the CSR product runs in parallel over the output rows).  Each row sums its
    taps in list order.
    """

    __slots__ = ("_sums", "_flat", "_numpy_rows", "compiled")

    def __init__(self, entries=(), compiled: bool = False) -> None:
        super().__init__(entries)
        self._sums: dict[tuple, torch.Tensor] = {}
        self._flat: tuple | None = None
        self._numpy_rows: list[tuple[np.ndarray, np.ndarray]] | None = None
        self.compiled = compiled  # the CSR is built by the compiled kernel

    def numpy_rows(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Each entry's ``(input rows, output rows)`` as numpy views (CPU int64), made once."""
        if self._numpy_rows is None:
            self._numpy_rows = [(i.numpy(), o.numpy()) for _, i, o in self]
        return self._numpy_rows

    def flat(self) -> tuple[list[int], np.ndarray, np.ndarray, np.ndarray]:
        """``(taps, counts, ins, outs)``: the entries' rows concatenated (CPU numpy int64),
        built once; entry ``e`` holds ``counts[e]`` consecutive pairs of tap ``taps[e]``."""
        if self._flat is None:
            taps = [t for t, _, _ in self]
            counts = np.array([len(o) for _, _, o in self], np.int64)
            ins = torch.cat([i for _, i, _ in self]) if self else torch.zeros(0, dtype=torch.int64)
            outs = torch.cat([o for _, _, o in self]) if self else torch.zeros(0, dtype=torch.int64)
            self._flat = (taps, counts, ins.cpu().numpy(), outs.cpu().numpy())
        return self._flat

    def num_pairs(self) -> int:
        """Pairs over all taps: the rows of the stacked per-pair products."""
        return sum(len(o) for _, _, o in self)

    def output_sum(self, num_rows: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """``(num_rows, num_pairs)`` CSR of ones: row r sums the stacked pairs into output r."""
        key = (num_rows, dtype)
        if key not in self._sums:
            build = _csr_sum_compiled if self.compiled else _csr_sum
            self._sums[key] = build([o for _, _, o in self], num_rows, dtype)
        return self._sums[key]


def _csr_sum_compiled(rows: list[torch.Tensor], num_rows: int, dtype: torch.dtype
                      ) -> torch.Tensor:
    """:func:`_csr_sum` with its structure built by :func:`kernels.csr_structure`."""
    stacked = torch.cat(rows) if rows else torch.zeros(0, dtype=torch.int64)
    crow, cols = kernels.csr_structure(stacked.numpy(), np.array([len(r) for r in rows]),
                                       num_rows)
    return _csr_tensor(torch.from_numpy(crow), torch.from_numpy(cols), num_rows, dtype)


def _csr_tensor(crow: torch.Tensor, cols: torch.Tensor, num_rows: int, dtype: torch.dtype
                ) -> torch.Tensor:
    """CSR ``(num_rows, P)`` of ones; int32 indices take the MKL kernel on CPU (3x faster
    than int64 here)."""
    index_dtype = torch.int32 if len(cols) < 2**31 else torch.int64
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "CSR support is in beta state"
        return torch.sparse_csr_tensor(crow.to(index_dtype), cols.to(index_dtype),
                                       torch.ones(len(cols), dtype=dtype, device=cols.device),
                                       size=(num_rows, len(cols)), check_invariants=False)


def _csr_sum(rows: list[torch.Tensor], num_rows: int, dtype: torch.dtype) -> torch.Tensor:
    """CSR ``(num_rows, P)`` of ones that sums ``P`` stacked pairs into their rows.

    ``rows[t]`` are the receiving rows of the pairs of the t-th entry (unique within an
    entry); they are stacked in entry order.  Row r's columns come out in entry order:
    each entry takes the next free slot of each of its rows (no sort).
    """
    device = rows[0].device if rows else torch.device("cpu")
    stacked = torch.cat(rows) if rows else torch.zeros(0, dtype=torch.int64, device=device)
    # int32 indices take the MKL kernel on CPU (3x faster than int64 here)
    index_dtype = torch.int32 if len(stacked) < 2**31 else torch.int64
    crow = torch.zeros(num_rows + 1, dtype=torch.int64, device=device)
    crow[1:] = torch.cumsum(torch.bincount(stacked, minlength=num_rows), 0)
    free = crow[:-1].clone()  # next free slot of each row
    cols = torch.empty(len(stacked), dtype=index_dtype, device=device)
    start = 0
    for r in rows:
        slot = free[r]
        cols[slot] = torch.arange(start, start + len(r), dtype=index_dtype, device=device)
        free[r] = slot + 1  # rows are unique within an entry
        start += len(r)
    if not torch.equal(free, crow[1:]):
        raise ValueError("a row receives two pairs of one tap: not a kernel map")
    return _csr_tensor(crow, cols, num_rows, dtype)


Hits = tuple[torch.Tensor, torch.Tensor, torch.Tensor]

# Taps of a k3 transposed conv in the order the parity groups of upsample_map visit them.
_UP_TAP_ORDER = [kx * 9 + ky * 3 + kz
                 for bits in product((0, 1), repeat=3)
                 for kx, ky, kz in product(*[(1,) if b == 0 else (0, 2) for b in bits])]


@dataclass
class _Level:
    """A level's coordinates for the compiled builders: keys in the widened box (as
    :class:`~integer_ros.model.sparse.tensor.CoordIndex` encodes them), ascending."""

    coords: np.ndarray  # (M, 4) int64
    keys: np.ndarray  # (M,) int64, strictly ascending
    lo: np.ndarray  # (4,) box corner
    strides: np.ndarray  # (4,) row-major strides of [b, x, y, z]


def _compiled_level(x: SparseTensor) -> _Level | None:
    """The compiled index of ``x``'s level, or None where the PyTorch builders run."""
    if x.cache.maps != "numba" or x.coords.device.type != "cpu" or len(x) == 0:
        return None

    def build() -> _Level | bool:
        coords = np.ascontiguousarray(x.coords.numpy(), dtype=np.int64)
        margin = np.array([0, _MARGIN, _MARGIN, _MARGIN])
        lo, hi = coords.min(0) - margin, coords.max(0) + margin
        size = (hi - lo + 1).tolist()
        if math.prod(size) >= 2**62:
            raise CloudFormatError(f"cloud extent of {size} cells is too large to index")
        strides = np.array([size[1] * size[2] * size[3], size[2] * size[3], size[3], 1])
        keys, rising = kernels._level_keys(coords, lo, strides)
        return _Level(coords, keys, lo, strides) if rising else False

    level = x.cache.get((x.level, 0, "level"), build)
    return level or None  # type: ignore[return-value]


def _grouped(counts: np.ndarray, ins: np.ndarray, outs: np.ndarray,
             swap: bool = False) -> dict[int, tuple[torch.Tensor, torch.Tensor]]:
    """``{tap: (input rows, output rows)}`` of the non-empty taps of grouped pairs."""
    n = counts.tolist()
    a, b = torch.from_numpy(ins).split(n), torch.from_numpy(outs).split(n)
    return {t: ((o, i) if swap else (i, o)) for t, (i, o, c) in enumerate(zip(a, b, n)) if c}


def _compiled_half(x: SparseTensor, kernel_size: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Compiled pairs of the first half of a stride-1 kernel's offsets, or None."""
    level = _compiled_level(x)
    if level is None:
        return None
    _check_kernel(kernel_size)
    s1, s2 = int(level.strides[1]), int(level.strides[2])
    return x.cache.get((x.level, kernel_size, "c_half"), lambda: kernels.stride1_half(
        level.keys, s1, s2, kernel_size // 2))  # type: ignore[return-value]


def _compiled_down(x: SparseTensor, kernel_size: int) -> tuple | None:
    """Compiled ``(coarse coords, counts, fine ins, coarse outs)`` of a stride-2 conv."""
    level = _compiled_level(x)
    if level is None or kernel_size != 3:
        return None

    def build() -> tuple:
        coarse, counts, ins, outs = kernels.downsample(level.coords, level.keys, level.lo,
                                                       level.strides)
        return torch.from_numpy(coarse), counts, ins, outs

    return x.cache.get((x.level, 3, "c_down"), build)  # type: ignore[return-value]


def _sub_kernel_taps(big: int, small: int, device: torch.device) -> torch.Tensor:
    """``(big**3,)`` tap of the ``small`` kernel with the same offset, -1 if outside it."""
    rb, rs = big // 2, small // 2
    d = torch.arange(-rb, rb + 1, device=device)
    dx, dy, dz = torch.meshgrid(d, d, d, indexing="ij")  # x slowest, as kernel_offsets
    inside = (dx.abs() <= rs) & (dy.abs() <= rs) & (dz.abs() <= rs)
    tap = ((dx + rs) * small + (dy + rs)) * small + (dz + rs)
    return torch.where(inside, tap, -1).reshape(-1)


def _half_hits(x: SparseTensor, kernel_size: int) -> Hits:
    """Hits at the first half of the offsets of a stride-1 kernel (see the module doc)."""
    def build() -> Hits:
        for big in range(13, kernel_size, -2):  # a larger kernel's hits hold ours
            if x.cache.peek((x.level, big, "half_hits")) is not None:
                rows, taps, found = _half_hits(x, big)
                small = _sub_kernel_taps(big, kernel_size, rows.device)[taps]
                keep = small >= 0
                return rows[keep], small[keep], found[keep]
        index = coord_index(x)
        return index.cube_hits(index.encode(x.coords), kernel_size // 2, half=True)

    _check_kernel(kernel_size)
    return x.cache.get((x.level, kernel_size, "half_hits"), build)  # type: ignore[return-value]


def _half_neighbours(x: SparseTensor, kernel_size: int) -> torch.Tensor:
    """Rows at the first half of the offsets ``(M, k**3 // 2)``, -1 where empty."""
    def build() -> torch.Tensor:
        return hits_table(*_half_hits(x, kernel_size), len(x), kernel_size**3 // 2, -1)

    return x.cache.get((x.level, kernel_size, "half"), build)  # type: ignore[return-value]


def neighbour_table(x: SparseTensor, kernel_size: int) -> torch.Tensor:
    """Stride-1 table ``(M, k**3)``: row of the voxel at each offset, ``M`` if empty."""
    def build() -> torch.Tensor:
        level = _compiled_level(x)
        if level is not None:
            _check_kernel(kernel_size)
            return torch.from_numpy(kernels.stride1_table(
                level.keys, int(level.strides[1]), int(level.strides[2]), kernel_size // 2))
        rows, taps, found = _half_hits(x, kernel_size)
        m, k = len(x), kernel_size**3
        table = hits_table(rows, taps, found, m, k, m).view(-1)
        # if j is i's neighbour at +d, then i is j's neighbour at -d
        table[found * k + (k - 1 - taps)] = rows
        centre = torch.arange(m, device=x.coords.device)
        table[centre * k + k // 2] = centre
        return table.view(m, k)

    return x.cache.get((x.level, kernel_size, "s1"), build)  # type: ignore[return-value]


def stride1_conv(x: SparseTensor, weight: torch.Tensor) -> torch.Tensor | None:
    """A stride-1 conv of ``x`` in compiled code from its level's keys (no table kept),
    or None where the compiled builders do not run (see :func:`kernels.stride1_conv`)."""
    level = _compiled_level(x)
    if level is None:
        return None
    k = round(weight.shape[0] ** (1 / 3))
    _check_kernel(k)
    return torch.from_numpy(kernels.stride1_conv(
        level.keys, int(level.strides[1]), int(level.strides[2]), k // 2, x.feats.numpy(),
        weight.detach().numpy()))


def _down_hits(x: SparseTensor, kernel_size: int) -> tuple[torch.Tensor, Hits]:
    """Coarse coordinates of a stride-2 conv and its hits (rows coarse, found fine)."""
    def build() -> tuple[torch.Tensor, Hits]:
        index = coord_index(x)
        coarse = x.coords.clone()
        coarse[:, 1:] = torch.div(coarse[:, 1:], 2, rounding_mode="floor")  # (M_in, 4)
        anchor = coarse.clone()
        anchor[:, 1:] *= 2  # within one cell of a real fine voxel: inside the key box
        # unique on 1-D keys (fast) instead of rows; key order is lexicographic order
        keys, inverse = torch.unique(index.encode(anchor), return_inverse=True)  # (M_out,)
        rep = torch.empty_like(keys).scatter_(0, inverse, torch.arange(
            len(inverse), device=keys.device))  # any fine row of each coarse voxel
        return coarse[rep], index.cube_hits(keys, kernel_size // 2)

    _check_kernel(kernel_size)
    return x.cache.get((x.level, kernel_size, "down_hits"), build)  # type: ignore[return-value]


def downsample_coords(x: SparseTensor, kernel_size: int = 3) -> torch.Tensor:
    """Coarser voxels of a stride-2 conv, as :func:`downsample_map` gives them."""
    down = _compiled_down(x, kernel_size)
    return down[0] if down is not None else _down_hits(x, kernel_size)[0]


def downsample_map(x: SparseTensor, kernel_size: int = 3) -> tuple[torch.Tensor, torch.Tensor]:
    """Coarser voxels of a stride-2 conv and its table.

    Returns:
        coords: ``(M_out, 4)`` unique ``[b, floor(x/2), floor(y/2), floor(z/2)]``, sorted.
        table: ``(M_out, k**3)`` row of the fine voxel ``2 * o + d``, ``M_in`` if empty.
    """
    def build() -> tuple[torch.Tensor, torch.Tensor]:
        down = _compiled_down(x, kernel_size)
        if down is not None:
            coords, counts, ins, outs = down
            return coords, torch.from_numpy(kernels.pairs_table(counts, ins, outs, len(coords),
                                                                27, len(x)))
        coords, hits = _down_hits(x, kernel_size)
        return coords, hits_table(*hits, len(coords), kernel_size**3, len(x))

    _check_kernel(kernel_size)
    return x.cache.get((x.level, kernel_size, "down"), build)  # type: ignore[return-value]


def upsample_map(x: SparseTensor, out: SparseTensor) -> list[tuple[torch.Tensor, ...]]:
    """Tables of a stride-2 k3 transposed conv from coarse ``x`` onto fine ``out``.

    Fine ``j`` receives coarse ``i`` through kernel tap ``k = j - 2 i + 1`` (per axis),
    so an even ``j`` has one candidate ``(i = j/2, k = 1)`` and an odd one two
    (``i = (j-1)/2, k = 2`` and ``i = (j+1)/2, k = 0``).  Fine voxels are grouped by
    the parity of their coordinates; each group gathers only its 1..8 possible taps.
    The table path (GPU) uses these; the pairs path does not need them.

    Returns:
        per parity group ``(rows, taps, table)``: fine rows ``(R,)``, tap indices
        ``(T,)`` into the 27 kernel weights, table ``(R, T)`` of coarse rows (``M_in`` if
        empty).
    """
    def build() -> list[tuple[torch.Tensor, ...]]:
        index = coord_index(x)
        dev = out.coords.device
        fine = out.coords[:, 1:]  # (M, 3)
        parity = fine & 1  # two's complement: odd negatives give 1 as well
        group = parity[:, 0] * 4 + parity[:, 1] * 2 + parity[:, 2]  # (M,)
        base = out.coords.clone()
        base[:, 1:] = torch.div(fine, 2, rounding_mode="floor")  # (M, 4)
        groups = []
        for g, bits in enumerate(product((0, 1), repeat=3)):
            rows = (group == g).nonzero(as_tuple=True)[0]
            if len(rows) == 0:
                continue
            # per axis (tap k, coarse delta): even -> (1, 0); odd -> (0, +1), (2, 0)
            axes = [[(1, 0)] if b == 0 else [(0, 1), (2, 0)] for b in bits]
            combos = list(product(*axes))
            taps = torch.tensor([kx * 9 + ky * 3 + kz for (kx, _), (ky, _), (kz, _) in combos],
                                dtype=torch.int64, device=dev)
            delta = torch.tensor([[0, dx, dy, dz] for (_, dx), (_, dy), (_, dz) in combos],
                                 dtype=torch.int64, device=dev)  # (T, 4)
            found = index.find(base[rows][:, None] + delta[None])  # (R, T)
            groups.append((rows, taps, torch.where(found >= 0, found, len(x))))
        return groups

    key = (out.level, 3, "up")
    entry = x.cache.get(key, lambda: (out.coords, build()))
    coords, groups = entry  # type: ignore[misc]
    _check_same_coords(coords, out.coords)
    return groups


def _check_same_coords(cached: torch.Tensor, coords: torch.Tensor) -> None:
    if cached is not coords and not torch.equal(cached, coords):
        raise ValueError("transposed conv onto coordinates that differ from the cached ones")


# --------------------------------------------------------------------------- row pairs

def _pairs_from_hits(rows: torch.Tensor, taps: torch.Tensor, found: torch.Tensor,
                     num_rows: int, num_taps: int, order: Sequence[int] | None = None) -> Pairs:
    """Group hits by tap: ``(tap, found, rows)`` per non-empty tap, rows ascending.

    ``order`` lists the taps in the order wanted (default ascending); a ``(row, tap)``
    pair must occur at most once.
    """
    rank = taps
    if order is not None:
        lookup = torch.empty(num_taps, dtype=torch.int64, device=taps.device)
        lookup[torch.tensor(order, device=taps.device)] = torch.arange(
            len(order), device=taps.device)
        rank = lookup[taps]
    perm = torch.sort(rank * num_rows + rows).indices  # unique keys: any sort is stable
    counts = torch.bincount(rank, minlength=num_taps).tolist()
    names = range(num_taps) if order is None else order
    return Pairs((int(t), i, o) for t, i, o, c in
                 zip(names, found[perm].split(counts), rows[perm].split(counts), counts) if c)


def _pairs_from_table(table: torch.Tensor, m_in: int, taps: Sequence[int]) -> Pairs:
    """Split a table ``(M_out, T)`` into per-column pairs; ``taps[t]`` names column t."""
    valid = table < m_in
    cols, rows = valid.T.nonzero(as_tuple=True)  # grouped by column
    counts = valid.sum(0).tolist()
    ins = table.view(-1)[rows * table.shape[1] + cols]
    return Pairs((int(tap), i, o) for tap, i, o in
                 zip(taps, ins.split(counts), rows.split(counts)) if len(o))


def stride1_pairs(x: SparseTensor, kernel_size: int) -> Pairs:
    """Pairs of a stride-1 conv, the centre (identity) tap left out."""
    def build() -> Pairs:
        half = kernel_size**3 // 2
        compiled = _compiled_half(x, kernel_size)
        if compiled is not None:
            first = [(t, i, o) for t, (i, o) in _grouped(*compiled).items()]
        else:
            first = _pairs_from_hits(*_half_hits(x, kernel_size), len(x), half)
        # tap t reads row i into row o, so the mirrored tap reads row o into row i
        return Pairs(first + [(2 * half - t, o, i) for t, i, o in first],
                     compiled=compiled is not None)

    return x.cache.get((x.level, kernel_size, "s1_pairs"), build)  # type: ignore[return-value]


def downsample_pairs(x: SparseTensor, kernel_size: int = 3) -> Pairs:
    """Pairs of a stride-2 conv (input rows are fine, output rows coarse)."""
    def build() -> Pairs:
        down = _compiled_down(x, kernel_size)
        if down is not None:
            return Pairs([(t, i, o) for t, (i, o) in _grouped(*down[1:]).items()],
                         compiled=True)
        coords, hits = _down_hits(x, kernel_size)
        return _pairs_from_hits(*hits, len(coords), kernel_size**3)

    return x.cache.get((x.level, kernel_size, "down_pairs"), build)  # type: ignore[return-value]


def upsample_pairs(x: SparseTensor, out: SparseTensor) -> Pairs:
    """Pairs of a stride-2 k3 transposed conv (input rows coarse, output rows fine).

    Onto the voxels whose stride-2 conv made ``x`` (the U-Net's skip), these are that
    conv's hits turned around: fine ``2 o + d`` receives coarse ``o`` through tap ``d``.
    Other targets are looked up through :func:`upsample_map`.
    """
    def build() -> Pairs:
        compiled = x.cache.peek((out.level, 3, "c_down"))
        if compiled is not None and compiled[0] is x.coords:
            # fine 2 o + d rises with coarse o, so each tap's fine rows stay ascending
            turned = _grouped(*compiled[1:], swap=True)
            return Pairs([(t, *turned[t]) for t in _UP_TAP_ORDER if t in turned],
                         compiled=True)
        down = x.cache.peek((out.level, 3, "down_hits"))
        if down is not None and down[0] is x.coords:
            coarse, taps, fine = down[1]
            return _pairs_from_hits(fine, taps, coarse, len(out), 27, _UP_TAP_ORDER)
        pairs = Pairs()
        for rows, taps, table in upsample_map(x, out):
            pairs += [(t, i, rows[o]) for t, i, o in
                      _pairs_from_table(table, len(x), taps.tolist())]
        return pairs

    key = (out.level, 3, "up_pairs")
    coords, pairs = x.cache.get(key, lambda: (out.coords, build()))  # type: ignore[misc]
    _check_same_coords(coords, out.coords)
    return pairs
