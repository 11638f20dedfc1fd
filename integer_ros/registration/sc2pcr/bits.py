"""The second-order compatibility of SC2-PCR from packed bits (numba popcounts).

``SC2[s, j] = C[s, j] * sum_k C[s, k] C[k, j]`` for 0/1 ``C`` is a count, so it needs no
float multiply: with row ``s`` of ``C`` and column ``j`` of ``C`` packed 64 to a word,
the sum is ``popcount(row_s & col_j)`` over ``N / 64`` words, and only the columns that
are compatible with the seed are counted (the others are zero).  On a LiDAR pair
(N = 5000, a quarter of the pairs compatible) that is ~30x fewer instructions than the
float32 GEMM, with the same exact integer counts.  The consensus sets only need the
``k1`` largest entries of each seed's row, so the kernel keeps those as it counts
(:func:`second_order_top`) and never writes the ``(S, N)`` rows.  Columns (not rows) are
packed because the soft matrix that ``C`` comes from is not exactly symmetric (its
distances come from a matmul expansion).
"""

from __future__ import annotations

import numpy as np
import torch

from integer_ros.compiled import threads

try:  # the estimator falls back to a GEMM without numba
    import numba
    from llvmlite import ir
    from numba import types
    from numba.extending import intrinsic

    AVAILABLE = True
    _jit = numba.njit(cache=True, nogil=True)
    _pjit = numba.njit(cache=True, nogil=True, parallel=True)

    @intrinsic
    def _popcount(typingctx, x):
        """``llvm.ctpop.i64``: one instruction, vectorised by LLVM in the word loop."""
        def codegen(context, builder, signature, args):
            fn = builder.module.declare_intrinsic("llvm.ctpop", [ir.IntType(64)])
            return builder.call(fn, args)

        return types.uint64(types.uint64), codegen
except ImportError:  # pragma: no cover - numba is a pinned dependency
    AVAILABLE = False


def words(n: int) -> int:
    """64-bit words per packed row of ``n`` bits."""
    return (n + 63) // 64


if AVAILABLE:
    @_jit
    def _pack_columns(block: np.ndarray, col_bits: np.ndarray, r0: int) -> None:
        """OR the bits ``block[r, j] > 0`` into ``col_bits[j]`` at bit ``r0 + r``.

        Reads the block row by row into one word per column (a small array that stays
        in L1), per 64-row word the block touches, then stores those words.
        """
        b, n = block.shape
        acc = np.empty(n, np.uint64)
        r = 0
        while r < b:
            word = (r0 + r) >> 6
            stop = min(b, ((word + 1) << 6) - r0)  # rows of this block in this word
            acc[:] = 0
            for i in range(r, stop):
                shift = np.uint64((r0 + i) & 63)
                row = block[i]
                for j in range(n):  # no branch: the loop vectorises
                    acc[j] |= np.uint64(row[j] > 0) << shift
            for j in range(n):
                col_bits[j, word] |= acc[j]
            r = stop

    @_jit
    def _pack_row(row: np.ndarray, out: np.ndarray) -> None:
        """Write the bits ``row[j] > 0`` into ``out`` (``words(len(row))`` words)."""
        n = row.shape[0]
        for word in range(out.shape[0]):
            acc = np.uint64(0)
            for b in range(min(64, n - word * 64)):
                acc |= np.uint64(row[word * 64 + b] > 0) << np.uint64(b)
            out[word] = acc

    @_jit
    def _pack_rows(rows: np.ndarray) -> np.ndarray:
        s, n = rows.shape
        out = np.empty((s, (n + 63) // 64), np.uint64)
        for i in range(s):
            _pack_row(rows[i], out[i])
        return out

    @_jit
    def _keep_top(vals: np.ndarray, idx: np.ndarray, filled: int, count: float, j: int) -> int:
        """Insert ``(count, j)`` into the descending ``vals`` / ``idx`` (first ``filled``
        slots in use); an equal count goes after the ones kept, so among equal counts the
        lowest columns stay.  Returns the new fill."""
        k = vals.shape[0]
        if filled == k:
            if count <= vals[k - 1]:
                return filled
            pos = k - 1
        else:
            pos = filled
            filled += 1
        while pos > 0 and vals[pos - 1] < count:
            vals[pos] = vals[pos - 1]
            idx[pos] = idx[pos - 1]
            pos -= 1
        vals[pos] = count
        idx[pos] = j
        return filled

    @_pjit
    def _second_order_top(row_bits: np.ndarray, col_bits: np.ndarray, n: int,
                          vals: np.ndarray, idx: np.ndarray) -> None:
        s, w = row_bits.shape
        for i in numba.prange(s):
            a = row_bits[i]
            top_v, top_i = vals[i], idx[i]
            filled = 0
            for word_index in range(w):
                word = a[word_index]
                while word:
                    low = word & (~word + np.uint64(1))  # lowest set bit
                    j = word_index * 64 + int(_popcount(low - np.uint64(1)))
                    word ^= low
                    b = col_bits[j]
                    count = np.uint64(0)
                    for v in range(w):
                        count += _popcount(a[v] & b[v])
                    filled = _keep_top(top_v, top_i, filled, np.float32(count), j)
            # fewer compatible columns than k: the first incompatible ones, count 0 (the
            # zero entries a top-k of the whole row takes)
            j = 0
            while filled < top_v.shape[0] and j < n:
                if not (a[j >> 6] >> np.uint64(j & 63)) & np.uint64(1):
                    top_v[filled] = 0.0
                    top_i[filled] = j
                    filled += 1
                j += 1

    @_pjit
    def _soft_and_bits(cols: np.ndarray, inv_thr2: float, soft: np.ndarray,
                       row_bits: np.ndarray) -> None:
        """Soft compatibility rows and their packed 0/1 bits, row by row in parallel.

        ``cols`` is ``(6, N)``: x, y, z of the source points, then of the target points
        (structure of arrays, so the column loop vectorises). The distances are direct
        differences: ``soft`` is exactly symmetric, so the packed rows are the packed
        columns as well.
        """
        n = cols.shape[1]
        xs, ys, zs, xt, yt, zt = cols[0], cols[1], cols[2], cols[3], cols[4], cols[5]
        inv = np.float32(inv_thr2)
        one = np.float32(1.0)
        zero = np.float32(0.0)
        for i in numba.prange(n):
            row = soft[i]
            ax, ay, az, bx, by, bz = xs[i], ys[i], zs[i], xt[i], yt[i], zt[i]
            for j in range(n):
                dx, dy, dz = ax - xs[j], ay - ys[j], az - zs[j]
                ex, ey, ez = bx - xt[j], by - yt[j], bz - zt[j]
                d = np.sqrt(dx * dx + dy * dy + dz * dz) - np.sqrt(ex * ex + ey * ey + ez * ez)
                row[j] = max(one - d * d * inv, zero)
            _pack_row(row, row_bits[i])  # while the row is in cache


def pack_columns_(block: torch.Tensor, col_bits: np.ndarray, r0: int) -> None:
    """Add rows ``r0 .. r0 + len(block)`` of a 0/positive CPU block to the packed columns."""
    _pack_columns(block.numpy(), col_bits, r0)


def columns(src: torch.Tensor, tgt: torch.Tensor) -> np.ndarray:
    """``(6, N) float32`` x, y, z of the source points, then of the target points: the
    structure of arrays the compiled loops read."""
    return np.ascontiguousarray(torch.cat([src, tgt], dim=1).T.numpy(), dtype=np.float32)


def soft_and_bits(src: torch.Tensor, tgt: torch.Tensor, d_thr: float, soft: torch.Tensor,
                  col_bits: np.ndarray) -> torch.Tensor:
    """The soft compatibility ``clamp(1 - d^2 / d_thr^2, 0)`` into ``soft`` and its hard
    0/1 matrix packed into ``col_bits``, in one compiled pass over the ``(N, N)`` entries.

    Args:
        src, tgt: ``(N, 3)`` float32 CPU points of the correspondences.
        d_thr: compatibility threshold (m).
        soft: ``(N, N) float32`` CPU output.
        col_bits: ``(N, words(N)) uint64`` output (every word is written).

    Returns:
        ``soft``.
    """
    _soft_and_bits(columns(src, tgt), 1.0 / (d_thr * d_thr), soft.numpy(), col_bits)
    return soft


def second_order_top(rows: torch.Tensor, col_bits: np.ndarray, k: int
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``k`` largest SC2 entries of each seed's row, without the ``(S, N)`` rows.

    ``SC2[s, j] = C[s, j] * sum_i C[s, i] C[i, j]`` with ``C = rows > 0``: what
    ``torch.topk((C[seeds] @ C) * C[seeds], k)`` selects, the same counts; among equal
    counts the lowest columns are kept (``torch.topk`` leaves that order open).

    Args:
        rows: ``(S, N)`` the seeds' rows of the soft (or hard) compatibility, CPU.
        col_bits: ``(N, words(N)) uint64``: bit ``i`` of word row ``j`` is ``C[i, j]``.
        k: entries per row, ``1 <= k <= N``.

    Returns:
        ``(S, k) float32`` counts, descending per row, and ``(S, k) int64`` their columns.
    """
    return second_order_top_bits(_pack_rows(np.ascontiguousarray(rows.numpy())), col_bits,
                                 rows.shape[1], k)


def second_order_top_bits(row_bits: np.ndarray, col_bits: np.ndarray, n: int, k: int
                          ) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`second_order_top` of the seeds' rows given packed: ``(S, words(n)) uint64``
    (for the symmetric compatibility, the seeds' rows of ``col_bits``)."""
    if not 1 <= k <= n:
        raise ValueError(f"k must be in [1, {n}], got {k}")
    s = row_bits.shape[0]
    vals = np.empty((s, k), np.float32)
    idx = np.empty((s, k), np.int64)
    _second_order_top(np.ascontiguousarray(row_bits), col_bits, n, vals, idx)
    return torch.from_numpy(vals), torch.from_numpy(idx)


def warm_up() -> None:
    """Compile (or load from the disk cache) the kernels on a tiny input (see
    :func:`integer_ros.model.sparse.kernels.warm_up`)."""
    if not AVAILABLE:
        return
    soft = torch.rand(70, 70)
    col_bits = np.zeros((70, words(70)), np.uint64)
    pack_columns_(soft, col_bits, 0)
    points = torch.rand(70, 3)
    with threads(1):
        soft_and_bits(points, points, 0.6, soft, col_bits)
        second_order_top(soft[:2], col_bits, 3)
