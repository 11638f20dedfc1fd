"""The soft compatibility's upper triangle and its leading eigenvector (numba, CPU).

The compatibility matrix is symmetric, so on the ``bits`` path (:mod:`.bits`) only its
upper triangle is computed and stored, row after row in one flat buffer: one compiled
pass writes ``C(i, j)`` for ``j >= i`` and the packed 0/1 columns of the whole matrix,
and the power iteration streams the triangle once per step (each entry serves row ``i``
and row ``j``).  Half the entries are computed and half the memory is read per step,
against :func:`~.bits.soft_and_bits` and a dense ``soft @ v``.  Rows go to threads in
64-row blocks, a long and a short one together (the triangle's rows shrink); the
triangle's rows are packed as they are made, and the packed columns of the whole matrix
are that and its transpose (64 x 64-bit blocks).
"""

from __future__ import annotations

import numpy as np
import torch

from integer_ros.compiled import threads
from integer_ros.registration.sc2pcr import bits
from integer_ros.registration.sc2pcr.compatibility import power_iteration

if bits.AVAILABLE:
    import numba

    _jit = numba.njit(cache=True, nogil=True)
    _pjit = numba.njit(cache=True, nogil=True, parallel=True)
    # the row's dot product may be summed in any order (vectorised): float32 rounding only
    _fast = numba.njit(cache=True, nogil=True, fastmath=True)

    # Loops below run over slices from 0 (``row[i:]``), so indices are provably
    # non-negative and LLVM vectorises them (no wraparound test per element).

    @_jit
    def _offset(i, n):
        """Where row ``i`` of the packed triangle starts (rows ``j >= i``, one after another)."""
        return i * n - (i * (i - 1)) // 2

    @_jit
    def _upper_rows(i0, i1, cols, inv, tri, up):
        """Rows ``i0 .. i1`` of the triangle and their packed bits (``j >= i`` only)."""
        n = cols.shape[1]
        one = np.float32(1.0)
        zero = np.float32(0.0)
        for i in range(i0, i1):
            ax, ay, az = cols[0, i], cols[1, i], cols[2, i]
            bx, by, bz = cols[3, i], cols[4, i], cols[5, i]
            xs, ys, zs = cols[0, i:], cols[1, i:], cols[2, i:]
            xt, yt, zt = cols[3, i:], cols[4, i:], cols[5, i:]
            start = _offset(i, n)
            row = tri[start:start + n - i]  # row[t] = C(i, i + t)
            for t in range(n - i):
                dx, dy, dz = ax - xs[t], ay - ys[t], az - zs[t]
                ex, ey, ez = bx - xt[t], by - yt[t], bz - zt[t]
                d = np.sqrt(dx * dx + dy * dy + dz * dz) - np.sqrt(ex * ex + ey * ey + ez * ez)
                row[t] = max(one - d * d * inv, zero)
            first = i >> 6
            up[i, :first] = 0
            acc = np.uint64(0)  # the first word: columns i .. of its 64
            for j in range(i, min(n, first * 64 + 64)):
                acc |= np.uint64(row[j - i] > zero) << np.uint64(j & 63)
            up[i, first] = acc
            for w in range(first + 1, up.shape[1]):
                acc = np.uint64(0)
                stop = min(64, n - w * 64)
                block = row[w * 64 - i:w * 64 - i + stop]
                for b in range(stop):  # no branch: the loop vectorises
                    acc |= np.uint64(block[b] > zero) << np.uint64(b)
                up[i, w] = acc

    @_jit
    def _transpose64(a):
        """In place: bit ``c`` of ``a[r]`` moves to bit ``r`` of ``a[c]`` (64 x 64 bits)."""
        j = 32
        m = np.uint64(0x00000000FFFFFFFF)
        while j:
            sj = np.uint64(j)
            for k in range(64):
                if k & j == 0:
                    t = ((a[k] >> sj) ^ a[k + j]) & m
                    a[k] ^= t << sj
                    a[k + j] ^= t
            j >>= 1
            m ^= m << np.uint64(j)

    @_pjit
    def _columns_of_upper(up, col_bits):
        """``col_bits = up | up^T``: the packed columns of the symmetric 0/1 matrix."""
        n, w = up.shape
        for bj in numba.prange(w):  # the column block: rows bj * 64 .. of col_bits
            a = np.empty(64, np.uint64)
            for bi in range(w):
                for r in range(64):
                    i = bi * 64 + r
                    a[r] = up[i, bj] if i < n else np.uint64(0)
                _transpose64(a)  # a[c] bit r = C[bi*64 + r, bj*64 + c]
                for c in range(64):
                    j = bj * 64 + c
                    if j < n:
                        col_bits[j, bi] = a[c] | up[j, bi]

    @_pjit
    def _soft_upper(cols, inv_thr2, tri, up):
        n = cols.shape[1]
        blocks = (n + 63) // 64
        inv = np.float32(inv_thr2)
        for p in numba.prange((blocks + 1) // 2):  # block p and its mirror: even work
            _upper_rows(p * 64, min(n, p * 64 + 64), cols, inv, tri, up)
            q = blocks - 1 - p
            if q != p:
                _upper_rows(q * 64, min(n, q * 64 + 64), cols, inv, tri, up)

    @_fast
    def _upper_rows_times(i0, i1, n, tri, v, y):
        for i in range(i0, i1):
            start = _offset(i, n)
            row = tri[start + 1:start + n - i]  # C(i, i + 1 ..)
            vv = v[i + 1:]
            yy = y[i + 1:]
            vi = v[i]
            acc = tri[start] * vi
            for t in range(n - i - 1):  # each entry read once serves rows i and i + 1 + t
                r = row[t]
                acc += r * vv[t]
                yy[t] += r * vi
            y[i] += acc

    @_pjit
    def _symmetric_times(n, tri, v, partial):
        """``partial[t]``: thread ``t``'s share of ``C @ v`` from the packed triangle."""
        blocks = (n + 63) // 64
        partial[:] = 0.0
        for p in numba.prange((blocks + 1) // 2):
            y = partial[numba.get_thread_id()]
            _upper_rows_times(p * 64, min(n, p * 64 + 64), n, tri, v, y)
            q = blocks - 1 - p
            if q != p:
                _upper_rows_times(q * 64, min(n, q * 64 + 64), n, tri, v, y)


def triangle_size(n: int) -> int:
    """Entries of the packed upper triangle (diagonal included) of an ``(n, n)`` matrix."""
    return n * (n + 1) // 2


def soft_upper(src: torch.Tensor, tgt: torch.Tensor, d_thr: float, tri: torch.Tensor,
               col_bits: np.ndarray) -> torch.Tensor:
    """The upper triangle (``j >= i``) of ``clamp(1 - d^2 / d_thr^2, 0)``, packed row
    after row into ``tri``, and the whole hard matrix packed by columns into ``col_bits``.

    Args:
        src, tgt: ``(N, 3)`` float32 CPU points of the correspondences.
        d_thr: compatibility threshold (m).
        tri: ``(triangle_size(N),) float32`` CPU buffer: row ``i`` (``N - i`` entries,
            columns ``i ..``) follows row ``i - 1``, the row-major order of the triangle.
        col_bits: ``(N, words(N)) uint64`` array; every word is written.

    Returns:
        ``tri``.
    """
    n = len(src)
    if tri.numel() != triangle_size(n):
        raise ValueError(f"tri must hold {triangle_size(n)} entries, got {tri.numel()}")
    up = np.empty_like(col_bits)  # the triangle's rows, packed
    with threads(torch.get_num_threads()):
        _soft_upper(bits.columns(src, tgt), 1.0 / (d_thr * d_thr), tri.numpy(), up)
        _columns_of_upper(up, col_bits)
    return tri


def leading_eigenvector_upper(tri: torch.Tensor, n: int, iters: int = 20,
                              tol: float = 0.0) -> torch.Tensor:
    """:func:`~.compatibility.leading_eigenvector` of the symmetric ``(n, n)`` matrix whose
    packed upper triangle is ``tri`` (:func:`soft_upper`): the same steps, start and
    stopping rule.

    Returns:
        ``(n,) float32`` unit-norm vector.
    """
    a = tri.numpy()
    with threads(torch.get_num_threads()):
        partial = np.zeros((numba.get_num_threads(), n), np.float32)

        def times(u: torch.Tensor) -> torch.Tensor:  # (N, 1) -> C @ u
            _symmetric_times(n, a, u.view(-1).numpy(), partial)
            return torch.from_numpy(partial.sum(axis=0)).view(n, 1)

        v = torch.full((n, 1), 1.0 / n ** 0.5)
        return power_iteration(times, v, iters, tol)[:, 0].contiguous()


def warm_up() -> None:
    """Compile (or load from the disk cache) the kernels on a tiny input."""
    if not bits.AVAILABLE:
        return
    points = torch.rand(70, 3)
    tri = torch.zeros(triangle_size(70))
    col_bits = np.zeros((70, bits.words(70)), np.uint64)
    with threads(1):
        soft_upper(points, points, 0.6, tri, col_bits)
        leading_eigenvector_upper(tri, 70, 3, 1e-4)
