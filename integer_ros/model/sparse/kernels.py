"""Compiled (numba) kernels: voxelisation, the kernel maps of every level and their sums.

Each function takes and returns plain numpy arrays and reproduces exactly what the
PyTorch builders of :mod:`~integer_ros.model.sparse.maps` and
:func:`~integer_ros.model.sparse.tensor.voxelize_fast` give: the same voxels, the same
(input, output) pairs in the same order (per tap, output rows ascending), the same CSR.
They rely on what the pipeline guarantees and the PyTorch code only exploits in part:
the coordinates of every level are unique and in lexicographic order, so a level's keys
come out sorted without a sort, a voxel's row is its rank, and for a fixed offset the
queried keys rise with the row: one merge pointer per ``(dx, dy)`` column finds all hits
(neighbours along z have consecutive keys) in ``O(M)`` steps, no binary search.

A level that breaks the order (coordinates built by hand) takes the PyTorch path; so do
tensors off the CPU.  Compiled code is cached on disk (``cache=True``): a process pays
the compilation once per machine, later ones load it in well under a second.
"""

from __future__ import annotations

import os

import numpy as np

try:  # a missing numba leaves the PyTorch builders, which give the same maps
    import numba

    VERSION = numba.__version__
    _jit = numba.njit(cache=True, nogil=True)
    _pjit = numba.njit(cache=True, nogil=True, parallel=True)
    _prange = numba.prange
except ImportError:  # pragma: no cover - numba is a pinned dependency
    numba = None
    VERSION = None
    _prange = range

    def _jit(fn):
        return fn

    _pjit = _jit

BACKENDS = ("numba", "torch")
# Which builder a KernelCache uses when not told: numba where importable.  The variable
# lets a user (or the bench's baseline column) pick the PyTorch builders instead.
ENV = "INTEGER_ROS_SPARSE_MAPS"


def default_backend() -> str:
    """``numba`` when importable and not overridden by ``$INTEGER_ROS_SPARSE_MAPS``."""
    wanted = os.environ.get(ENV, "").strip().lower()
    if wanted == "torch" or VERSION is None:
        return "torch"
    return "numba"


def check_backend(name: str) -> str:
    if name not in BACKENDS:
        raise ValueError(f"maps backend '{name}': use one of {', '.join(BACKENDS)}")
    if name == "numba" and VERSION is None:
        raise ValueError("maps backend 'numba' needs the numba package (requirements.txt)")
    return name


# --------------------------------------------------------------------------- voxels

@_jit
def _first_of_each_key(key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique keys ascending and the index of each one's first occurrence.

    An open-addressing hash finds the unique keys in one pass; only those (a sixth of
    the points of a LiDAR scan at 0.3 m) are sorted.
    """
    n = key.shape[0]
    bits = 1
    while (1 << bits) < 2 * n:
        bits += 1
    mask = np.uint64((1 << bits) - 1)
    slots = np.full(1 << bits, -1, np.int64)  # index into uniq
    uniq = np.empty(n, np.int64)
    first = np.empty(n, np.int64)
    count = 0
    mult = np.uint64(0x9E3779B97F4A7C15)
    shift = np.uint64(64 - bits)
    for i in range(n):
        k = key[i]
        h = (np.uint64(k) * mult) >> shift
        while True:
            s = slots[h]
            if s < 0:
                slots[h] = count
                uniq[count] = k
                first[count] = i
                count += 1
                break
            if uniq[s] == k:
                break
            h = (h + np.uint64(1)) & mask
    order = np.argsort(uniq[:count])
    return uniq[:count][order], first[:count][order]


@_jit
def _box(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis min and max of ``(N, 3)`` int64 rows in one pass (numpy's axis-0
    reductions of a narrow C-ordered array are strided and several times slower)."""
    lo = q[0].copy()
    hi = q[0].copy()
    for i in range(1, q.shape[0]):
        for a in range(3):
            v = q[i, a]
            if v < lo[a]:
                lo[a] = v
            elif v > hi[a]:
                hi[a] = v
    return lo, hi


@_jit
def _mixed_radix(q: np.ndarray, lo: np.ndarray, size: np.ndarray) -> np.ndarray:
    key = np.empty(q.shape[0], np.int64)
    for i in range(q.shape[0]):
        key[i] = ((q[i, 0] - lo[0]) * size[1] + (q[i, 1] - lo[1])) * size[2] + (q[i, 2] - lo[2])
    return key


def voxel_key(q: np.ndarray) -> np.ndarray | None:
    """:func:`integer_ros.registration.preprocess.voxel_key` compiled: the same keys
    (mixed radix over the occupied box, lexicographic order), None past 2**62 cells."""
    q = np.ascontiguousarray(q, dtype=np.int64)
    lo, hi = _box(q)
    size = hi - lo + 1
    if float(np.prod(size.astype(np.float64))) >= 2.0**62:
        return None
    return _mixed_radix(q, lo, size)


def first_of_each_key(key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(key, return_index=True)`` for int64 keys, without sorting every key."""
    return _first_of_each_key(np.ascontiguousarray(key, dtype=np.int64))


# --------------------------------------------------------------------------- levels

@_jit
def _level_keys(coords: np.ndarray, lo: np.ndarray, strides: np.ndarray
                ) -> tuple[np.ndarray, bool]:
    """Keys of ``(M, 4)`` coordinates and whether they rise strictly (sorted, unique)."""
    m = coords.shape[0]
    keys = np.empty(m, np.int64)
    rising = True
    for i in range(m):
        k = 0
        for a in range(4):
            k += (coords[i, a] - lo[a]) * strides[a]
        keys[i] = k
        if i > 0 and k <= keys[i - 1]:
            rising = False
    return keys, rising


@_jit
def _column_deltas(s1: int, s2: int, radius: int) -> np.ndarray:
    """Key offset of the first z cell of each ``(dx, dy)`` column of a ``(2r+1)^3`` cube."""
    k = 2 * radius + 1
    delta = np.empty(k * k, np.int64)
    for c in range(k * k):
        delta[c] = (c // k - radius) * s1 + (c % k - radius) * s2 - radius
    return delta


@_jit
def _cube_pairs(queries: np.ndarray, keys: np.ndarray, s1: int, s2: int, radius: int,
                ncol: int, last_width: int, num_taps: int
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hits of the first ``ncol`` ``(dx, dy)`` columns of a ``(2r+1)^3`` cube, grouped.

    ``queries`` and ``keys`` rise, so each column's window start rises with the query and
    one pointer walks ``keys`` once per column.  A column's taps are consecutive, so its
    hits are grouped by tap (query rows ascending within each) right after the scan.

    Returns:
        ``(counts per tap, input rows, output rows)``: tap ``t`` reads key row
        ``ins[p]`` into query row ``outs[p]`` for its ``counts[t]`` consecutive entries.
    """
    k = 2 * radius + 1
    m, n = queries.shape[0], keys.shape[0]
    counts = np.zeros(num_taps, np.int64)
    bound = m * ((ncol - 1) * k + last_width)
    ins = np.empty(bound, np.int64)
    outs = np.empty(bound, np.int64)
    col_in = np.empty(m * k, np.int64)
    col_out = np.empty(m * k, np.int64)
    col_dz = np.empty(m * k, np.int64)
    slot = np.empty(k, np.int64)
    deltas = _column_deltas(s1, s2, radius)
    total = 0
    for c in range(ncol):
        delta = deltas[c]
        width = last_width if c == ncol - 1 else k
        j, h = 0, 0
        for row in range(m):
            start = queries[row] + delta
            while j < n and keys[j] < start:
                j += 1
            p = j
            while p < n and keys[p] < start + width:
                dz = keys[p] - start
                col_in[h], col_out[h], col_dz[h] = p, row, dz
                counts[c * k + dz] += 1
                h += 1
                p += 1
        at = total
        for dz in range(k):
            slot[dz] = at
            at += counts[c * k + dz] if c * k + dz < num_taps else 0
        for i in range(h):
            dz = col_dz[i]
            ins[slot[dz]] = col_in[i]
            outs[slot[dz]] = col_out[i]
            slot[dz] += 1
        total += h
    return counts, ins[:total], outs[:total]


@_jit
def _stride1_table(keys: np.ndarray, s1: int, s2: int, radius: int) -> np.ndarray:
    """Stride-1 neighbour table ``(M, k**3)``, ``M`` where empty, row by row.

    One pointer per ``(dx, dy)`` column walks ``keys`` as the rows rise, so each row's
    ``k**3`` entries are written once, in order (no scattered writes into the table).
    """
    k = 2 * radius + 1
    width = k**3
    m = keys.shape[0]
    ncol = k * k
    table = np.empty((m, width), np.int64)
    delta = _column_deltas(s1, s2, radius)
    ptr = np.zeros(ncol, np.int64)
    for row in range(m):
        out = table[row]
        out[:] = m
        for c in range(ncol):
            start = keys[row] + delta[c]
            j = ptr[c]
            while j < m and keys[j] < start:
                j += 1
            ptr[c] = j
            while j < m and keys[j] < start + k:
                out[c * k + (keys[j] - start)] = j
                j += 1
    return table


def stride1_half(keys: np.ndarray, s1: int, s2: int, radius: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs at the first half of the offsets of a stride-1 cube (before the centre).

    Returns ``(counts (K//2,), ins, outs)``: tap ``t`` reads input row ``ins[p]`` into
    output row ``outs[p]`` for the ``counts[t]`` entries of its group.
    """
    k = 2 * radius + 1
    return _cube_pairs(keys, keys, s1, s2, radius, k * k // 2 + 1, radius, k**3 // 2)


@_jit
def _coarse_anchors(coords: np.ndarray, lo: np.ndarray, strides: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Fine-grid keys of the coarse voxels ``2 * floor(c / 2)``, unique and ascending,
    and the coarse coordinates ``[b, floor(x/2), floor(y/2), floor(z/2)]`` in that order."""
    m = coords.shape[0]
    anchor = np.empty(m, np.int64)
    for i in range(m):
        k = (coords[i, 0] - lo[0]) * strides[0]
        for a in range(1, 4):
            k += (((coords[i, a] >> 1) << 1) - lo[a]) * strides[a]  # >> floors negatives
        anchor[i] = k
    uniq = np.unique(anchor)
    coarse = np.empty((uniq.shape[0], 4), np.int64)
    for o in range(uniq.shape[0]):
        rest = uniq[o]
        for a in range(4):
            u = rest // strides[a]
            rest -= u * strides[a]
            coarse[o, a] = u + lo[a]
        for a in range(1, 4):
            coarse[o, a] >>= 1  # the anchor is even: exact
    return uniq, coarse


def downsample(coords: np.ndarray, keys: np.ndarray, lo: np.ndarray, strides: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Coarse voxels of a stride-2 k3 conv and its pairs (inputs fine, outputs coarse).

    Returns ``(coarse coords (M_out, 4), counts (27,), ins, outs)``.
    """
    anchors, coarse = _coarse_anchors(coords, lo, strides)
    counts, ins, outs = _cube_pairs(anchors, keys, int(strides[1]), int(strides[2]), 1, 9, 3,
                                    27)
    return coarse, counts, ins, outs


@_jit
def _table(counts: np.ndarray, ins: np.ndarray, outs: np.ndarray, m_out: int, width: int,
           fill_value: int) -> np.ndarray:
    """``(m_out, width)`` table with ``ins`` at ``(outs, tap)``."""
    table = np.full((m_out, width), fill_value, np.int64)
    p = 0
    for t in range(counts.shape[0]):
        for _ in range(counts[t]):
            table[outs[p], t] = ins[p]
            p += 1
    return table


def stride1_table(keys: np.ndarray, s1: int, s2: int, radius: int) -> np.ndarray:
    """Stride-1 neighbour table ``(M, (2r+1)**3)`` of a level's keys, ``M`` where empty."""
    return _stride1_table(keys, s1, s2, radius)


def pairs_table(counts: np.ndarray, ins: np.ndarray, outs: np.ndarray, m_out: int,
                width: int, fill_value: int) -> np.ndarray:
    """Table ``(m_out, width)`` of grouped pairs, ``fill_value`` where empty."""
    return _table(counts, ins, outs, m_out, width, fill_value)


# --------------------------------------------------------------------------- convolution

@_pjit
def _table_conv(feats: np.ndarray, weight: np.ndarray, table: np.ndarray, out: np.ndarray
                ) -> None:
    """``out[o] = sum_t feats[table[o, t]] @ weight[t]``; entries ``>= M_in`` read zeros."""
    m_in, c_in = feats.shape
    c_out = weight.shape[2]
    for o in _prange(table.shape[0]):
        acc = np.zeros(c_out, np.float32)
        for t in range(table.shape[1]):
            i = table[o, t]
            if i >= m_in:
                continue
            for ci in range(c_in):
                x = feats[i, ci]
                for co in range(c_out):
                    acc[co] += x * weight[t, ci, co]
        for co in range(c_out):
            out[o, co] = acc[co]


def table_conv(feats: np.ndarray, weight: np.ndarray, table: np.ndarray) -> np.ndarray:
    """A sparse conv over a neighbour table without gathering it: ``(M_in, C_in)``,
    ``(K, C_in, C_out)``, ``(M_out, K)`` -> ``(M_out, C_out)`` float32.

    The value of :func:`~integer_ros.model.sparse.conv.gather_matmul` (table entries
    ``M_in`` read zeros) with each output row summed tap by tap in one loop, so the
    ``(M_out, K * C_in)`` gathered matrix is never written: the first conv of the
    backbone (one input channel, 125 taps) is a read of the table and a few rows of
    weights per voxel.  Runs on the caller's torch thread count.
    """
    from integer_ros.compiled import threads

    feats = np.ascontiguousarray(feats, dtype=np.float32)
    weight = np.ascontiguousarray(weight, dtype=np.float32)
    if table.shape[1] != weight.shape[0] or feats.shape[1] != weight.shape[1]:
        raise ValueError(f"table_conv: table {table.shape}, feats {feats.shape} and weight "
                         f"{weight.shape} do not fit")
    out = np.empty((table.shape[0], weight.shape[2]), np.float32)
    with threads():
        _table_conv(feats, weight, np.ascontiguousarray(table), out)
    return out


@_pjit
def _stride1_conv(keys: np.ndarray, s1: int, s2: int, radius: int, feats: np.ndarray,
                  weight: np.ndarray, out: np.ndarray, chunks: int) -> None:
    """``out[o] = sum`` over the occupied offsets ``d`` of row ``o``: ``feats[o + d] @ weight[d]``.

    The rows are cut into ``chunks`` runs; each run starts its ``(dx, dy)`` column
    pointers by a binary search and then walks them as in :func:`_stride1_table`.
    """
    k = 2 * radius + 1
    ncol = k * k
    m = keys.shape[0]
    c_in = feats.shape[1]
    c_out = weight.shape[2]
    delta = _column_deltas(s1, s2, radius)
    step = (m + chunks - 1) // chunks
    for ch in _prange(chunks):
        lo = ch * step
        hi = min(m, lo + step)
        if lo >= hi:
            continue
        ptr = np.empty(ncol, np.int64)
        for c in range(ncol):
            ptr[c] = np.searchsorted(keys, keys[lo] + delta[c])
        acc = np.empty(c_out, np.float32)
        for row in range(lo, hi):
            acc[:] = 0.0
            for c in range(ncol):
                start = keys[row] + delta[c]
                j = ptr[c]
                while j < m and keys[j] < start:
                    j += 1
                ptr[c] = j
                while j < m and keys[j] < start + k:
                    t = c * k + (keys[j] - start)
                    for ci in range(c_in):
                        x = feats[j, ci]
                        for co in range(c_out):
                            acc[co] += x * weight[t, ci, co]
                    j += 1
            for co in range(c_out):
                out[row, co] = acc[co]


def stride1_conv(keys: np.ndarray, s1: int, s2: int, radius: int, feats: np.ndarray,
                 weight: np.ndarray) -> np.ndarray:
    """A stride-1 sparse conv of a level straight from its keys: no table, no pairs.

    ``(M, C_in)`` features and ``((2r+1)**3, C_in, C_out)`` weights -> ``(M, C_out)``
    float32, the value of :func:`table_conv` over :func:`stride1_table` (taps summed in
    table order). The backbone's first conv (one input channel, 125 taps) reads each
    voxel's neighbours once and writes neither the ``(M, 125)`` table nor the gathered
    matrix. Runs on the caller's torch thread count.
    """
    from integer_ros.compiled import threads

    k = 2 * radius + 1
    feats = np.ascontiguousarray(feats, dtype=np.float32)
    weight = np.ascontiguousarray(weight, dtype=np.float32)
    if weight.shape[0] != k**3 or feats.shape[1] != weight.shape[1] or len(feats) != len(keys):
        raise ValueError(f"stride1_conv: keys {keys.shape}, feats {feats.shape} and weight "
                         f"{weight.shape} do not fit a k{k} conv")
    out = np.empty((len(keys), weight.shape[2]), np.float32)
    with threads() as num:
        _stride1_conv(keys, s1, s2, radius, feats, weight, out, max(1, 8 * num))
    return out


# --------------------------------------------------------------------------- subsets

@_jit
def _grow(ins: np.ndarray, outs: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """``keep`` or-ed with every input row that a kept output row reads."""
    grown = keep.copy()
    for p in range(outs.shape[0]):
        if keep[outs[p]]:
            grown[ins[p]] = True
    return grown


def grow(ins: np.ndarray, outs: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """Rows of ``keep`` (a bool mask) and the inputs they read through pairs ``ins -> outs``."""
    return _grow(ins, outs, keep)


@_jit
def _restrict(counts: np.ndarray, ins: np.ndarray, outs: np.ndarray, pos_out: np.ndarray,
              pos_in: np.ndarray, renumber_in: bool
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    kept = np.zeros(counts.shape[0], np.int64)
    new_in = np.empty(ins.shape[0], np.int64)
    new_out = np.empty(outs.shape[0], np.int64)
    p, q = 0, 0
    ok = True
    for e in range(counts.shape[0]):
        for _ in range(counts[e]):
            o = pos_out[outs[p]]
            if o >= 0:
                i = pos_in[ins[p]] if renumber_in else ins[p]
                if i < 0:
                    ok = False
                new_in[q], new_out[q] = i, o
                kept[e] += 1
                q += 1
            p += 1
    return kept, new_in[:q], new_out[:q], ok


def restrict(counts: np.ndarray, ins: np.ndarray, outs: np.ndarray, pos_out: np.ndarray,
             pos_in: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grouped pairs kept where ``pos_out[out] >= 0``, outputs renumbered to ``pos_out``
    and inputs to ``pos_in`` (unless None); the order is kept.

    Raises:
        ValueError: a kept pair reads an input with ``pos_in < 0``.
    """
    renumber = pos_in is not None
    kept, new_in, new_out, ok = _restrict(counts, ins, outs, pos_out,
                                          pos_in if renumber else pos_out, renumber)
    if not ok:
        raise ValueError("restricted conv: a kept output reads an input outside in_rows")
    return kept, new_in, new_out


# --------------------------------------------------------------------------- sums

@_jit
def _csr(rows: np.ndarray, lengths: np.ndarray, num_rows: int
         ) -> tuple[np.ndarray, np.ndarray, bool]:
    """CSR structure summing stacked pairs into their rows, columns in entry order."""
    crow = np.zeros(num_rows + 1, np.int64)
    for p in range(rows.shape[0]):
        crow[rows[p] + 1] += 1
    for r in range(num_rows):
        crow[r + 1] += crow[r]
    free = crow[:-1].copy()
    last = np.full(num_rows, -1, np.int64)  # last entry that wrote to the row
    cols = np.empty(rows.shape[0], np.int64)
    p = 0
    for e in range(lengths.shape[0]):
        for _ in range(lengths[e]):
            r = rows[p]
            if last[r] == e:
                return crow, cols, False
            last[r] = e
            cols[free[r]] = p
            free[r] += 1
            p += 1
    return crow, cols, True


def csr_structure(rows: np.ndarray, lengths: np.ndarray, num_rows: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``(crow (num_rows + 1,), cols (P,))`` int64 of the stacked pair sum.

    Raises:
        ValueError: a row receives two pairs of one entry (not a kernel map).
    """
    crow, cols, ok = _csr(np.ascontiguousarray(rows, dtype=np.int64),
                          np.ascontiguousarray(lengths, dtype=np.int64), num_rows)
    if not ok:
        raise ValueError("a row receives two pairs of one tap: not a kernel map")
    return crow, cols


@_jit
def _add_rows(out: np.ndarray, rows: np.ndarray, src: np.ndarray) -> None:
    width = out.shape[1]
    for p in range(rows.shape[0]):
        r = rows[p]
        for c in range(width):
            out[r, c] += src[p, c]


def add_rows(out: np.ndarray, rows: np.ndarray, src: np.ndarray) -> None:
    """``out[rows[p]] += src[p]`` for every ``p`` in order, in place: what torch's
    ``index_add_(0, rows, src)`` computes on the CPU, bit for bit (the same additions in
    the same order), at a third of its time for a sparse conv's taps (15k rows of 32
    channels: 0.12 ms against 0.39)."""
    _add_rows(out, rows, src)


@_jit
def _gather_rows(src: np.ndarray, rows: np.ndarray, out: np.ndarray) -> None:
    width = src.shape[1]
    for p in range(rows.shape[0]):
        r = rows[p]
        for c in range(width):
            out[p, c] = src[r, c]


def gather_rows(src: np.ndarray, rows: np.ndarray, out: np.ndarray) -> None:
    """``out[p] = src[rows[p]]`` for every ``p``, in place: ``index_select``'s copy into a
    buffer the caller keeps (a sparse conv's tap gathers ~530 times a describe; most of
    ``index_select``'s time on a tap's rows is its call)."""
    _gather_rows(src, rows, out)


def warm_up() -> None:
    """Compile (or load from the disk cache) every kernel on a tiny input.

    The first call of a numba function compiles it: seconds the first time on a
    machine, well under one once cached.  A long-running caller (the register node)
    calls this at start so that its first scan does not pay it.
    """
    if VERSION is None:
        return
    q = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0], [0, 0, 1]], np.int64)
    key = voxel_key(q)
    first_of_each_key(key)
    coords = np.concatenate([np.zeros((3, 1), np.int64), q[:3]], axis=1)
    lo = coords.min(0) - np.array([0, 8, 8, 8])
    size = coords.max(0) + np.array([0, 8, 8, 8]) - lo + 1
    strides = np.array([size[1] * size[2] * size[3], size[2] * size[3], size[3], 1])
    keys, _ = _level_keys(coords, lo, strides)
    counts, _, outs = stride1_half(np.sort(keys), int(strides[1]), int(strides[2]), 1)
    stride1_table(np.sort(keys), int(strides[1]), int(strides[2]), 2)
    _, dc, di, do = downsample(coords, keys, lo, strides)
    pairs_table(dc, di, do, 2, 27, 3)
    csr_structure(outs, counts, 3)
    add_rows(np.zeros((2, 2), np.float32), np.array([1, 1], np.int64),
             np.ones((2, 2), np.float32))
    gather_rows(np.ones((2, 2), np.float32), np.array([1, 1], np.int64),
                np.zeros((2, 2), np.float32))
    table_conv(np.ones((2, 1), np.float32), np.ones((2, 1, 2), np.float32),
               np.array([[0, 2], [1, 0]], np.int64))
    restrict(dc, di, do, np.arange(2), np.arange(3))
    grow(di, do, np.ones(3, np.bool_))
    stride1_conv(np.sort(keys), int(strides[1]), int(strides[2]), 2, np.ones((3, 1), np.float32),
                 np.ones((125, 1, 2), np.float32))
