"""The matrices of SC2-PCR: spatial compatibility, its leading eigenvector, SC2 and the
consensus sets (torch, device agnostic; :mod:`integer_ros.registration.sc2pcr.estimator` puts them together).

The ``(N, N)`` matrices are the cost of the estimator (N = 8000: 256 MB of float32), so
they are built in row blocks that stay in the CPU caches, every pass is in place, and a
separate 0/1 matrix (int8 on AMX CPUs) is written in the same pass as the soft one
instead of a second sweep over it.
"""

from __future__ import annotations

import numpy as np
import torch

from integer_ros.compiled import threads
from integer_ros.registration.sc2pcr import bits

# Rows of the (N, N) matrices built per block: 256 K elements (1 MB of float32 per
# temporary) keep the ~9 element-wise passes of a block in L2; 4x larger blocks measured
# ~25 % slower on a 2 MB-L2 Xeon (N = 8000), 16x smaller ones pay the per-op overhead.
_BLOCK_ELEMENTS = 1 << 18


def _gather(points: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """``points[index]`` for an ``(S, k)`` index: ``(S, k, 3)``.

    ``index_select`` on the flat index: advanced indexing with a 2-D index takes a slow
    path on the CPU (about 100x slower for 1600 x 30 rows).
    """
    return points.index_select(0, index.reshape(-1)).view(*index.shape, points.shape[-1])


def _augmented(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(N, 5)`` factors whose product is the squared distance matrix.

    ``|p_i - p_j|^2 = [p_i, |p_i|^2, 1] . [-2 p_j, 1, |p_j|^2]``: one thin matmul per
    block instead of ``torch.cdist`` and its extra passes.
    """
    sq = (points * points).sum(dim=1, keepdim=True)  # (N, 1)
    ones = torch.ones_like(sq)
    return torch.cat([points, sq, ones], dim=1), torch.cat([-2.0 * points, ones, sq], dim=1)


def compatibility(src: torch.Tensor, tgt: torch.Tensor, d_thr: float,
                  out: torch.Tensor | None = None,
                  hard: torch.Tensor | None = None,
                  col_bits: np.ndarray | None = None) -> torch.Tensor:
    """Soft spatial compatibility ``clamp(1 - d^2 / d_thr^2, 0)``,
    ``d_ij = | |x_i - x_j| - |y_i - y_j| |``.

    Built in row blocks, in place, so no (N, N) temporary besides the output exists.

    Args:
        src: ``(N, 3)`` source points of the correspondences (float32, centred: the
            distances come from a matmul expansion that loses precision far out).
        tgt: ``(N, 3)`` target points.
        d_thr: compatibility threshold (m).
        out: optional ``(N, N) float32`` buffer to write into.
        hard: optional ``(N, N)`` buffer (any dtype) that receives the hard
            compatibility ``d < d_thr`` as 0/1, block by block while the soft block is
            still in cache (what :func:`hard_compatibility_` computes afterwards).
        col_bits: optional zeroed ``(N, ceil(N / 64)) uint64`` array (CPU) that receives
            the hard compatibility packed by columns
            (:mod:`integer_ros.registration.sc2pcr.bits`). Without ``hard``, on the CPU
            with numba, the whole matrix is then one compiled pass
            (:func:`~integer_ros.registration.sc2pcr.bits.soft_and_bits`, direct
            differences: exactly symmetric, within ~1e-6 of the blocked torch pass).

    Returns:
        ``(N, N) float32`` soft compatibility; it is > 0 exactly where ``d < d_thr``.
    """
    n = len(src)
    soft = torch.empty(n, n, dtype=torch.float32, device=src.device) if out is None else out
    if col_bits is not None and hard is None and src.device.type == "cpu" and bits.AVAILABLE:
        with threads(torch.get_num_threads()):
            return bits.soft_and_bits(src.float(), tgt.float(), d_thr, soft, col_bits)
    src_l, src_r = _augmented(src)  # (N, 5) x2
    tgt_l, tgt_r = _augmented(tgt)
    one = torch.ones((), device=src.device)
    rows = max(1, _BLOCK_ELEMENTS // max(1, n))
    for r0 in range(0, n, rows):
        r1 = min(n, r0 + rows)
        # clamp_min: rounding makes tiny squares negative; 1e-30 also avoids sqrt(0),
        # which takes a slow path on the CPU.
        ds = (src_l[r0:r1] @ src_r.T).clamp_(min=1e-30).sqrt_()  # (b, N)
        dt = (tgt_l[r0:r1] @ tgt_r.T).clamp_(min=1e-30).sqrt_()
        d = ds.sub_(dt)
        block = soft[r0:r1]
        torch.addcmul(one, d, d, value=-1.0 / (d_thr * d_thr), out=block)
        block.clamp_(min=0.0)
        if hard is not None:
            torch.gt(block, 0.0, out=hard[r0:r1])  # 0/1 in hard's dtype
        if col_bits is not None:
            bits.pack_columns_(block, col_bits, r0)
    return soft


def hard_compatibility_(soft: torch.Tensor, dtype: torch.dtype = torch.float32,
                        out: torch.Tensor | None = None) -> torch.Tensor:
    """Hard compatibility ``d < d_thr`` as 0/1 from the soft matrix, overwriting it.

    ``soft`` is in [0, 1] and > 0 exactly where ``d < d_thr``, so ``ceil`` is the hard
    matrix: computed in place, it saves a pass and, for float32, the memory of a copy.

    Args:
        soft: ``(N, N) float32`` from :func:`compatibility`; destroyed.
        dtype: dtype of the result (the matmul dtype of the SC2 step).
        out: optional ``(N, N)`` buffer of ``dtype`` to write into.

    Returns:
        ``(N, N)`` 0/1 matrix; ``soft`` itself when ``dtype`` is float32.
    """
    if dtype == soft.dtype:
        return soft.ceil_()
    hard = torch.empty(soft.shape, dtype=dtype, device=soft.device) if out is None else out
    rows = max(1, _BLOCK_ELEMENTS // max(1, soft.shape[1]))
    for r0 in range(0, len(soft), rows):
        hard[r0:r0 + rows] = soft[r0:r0 + rows].ceil_()
    return hard


def leading_eigenvector(M: torch.Tensor, iters: int = 20, tol: float = 0.0) -> torch.Tensor:
    """Leading eigenvector of (batched) non-negative symmetric matrices by power iteration.

    Args:
        M: ``(..., N, N)`` matrices.
        iters: at most this many multiplications.
        tol: stop early once no entry of the unit vector moves by more than
            ``tol * max|v|`` (0: always run ``iters`` steps).

    Returns:
        ``(..., N)`` unit-norm vectors (non-negative for non-negative M).
    """
    v = torch.ones(*M.shape[:-1], 1, dtype=M.dtype, device=M.device)  # (..., N, 1)
    return power_iteration(lambda u: M @ u, v / (M.shape[-1] ** 0.5), iters, tol)[..., 0]


def power_iteration(times, v: torch.Tensor, iters: int, tol: float) -> torch.Tensor:
    """The steps of :func:`leading_eigenvector` from ``v`` (``(..., N, 1)``), with the
    matrix given as its product ``times(u) = M @ u`` (the packed triangle's: upper.py)."""
    for _ in range(iters):
        nxt = times(v)
        nxt = nxt / (torch.linalg.vector_norm(nxt, dim=-2, keepdim=True) + 1e-6)
        # The check costs one reduction: cheap next to a pass over M.
        done = tol > 0 and bool((nxt - v).abs().max() <= tol * nxt.abs().max())
        v = nxt
        if done:
            break
    return v


def second_order_compatibility(hard: torch.Tensor, seeds: torch.Tensor) -> torch.Tensor:
    """SC2 rows of the seeds, ``(C @ C)[seeds] * C[seeds]``, without forming ``C @ C``.

    Args:
        hard: ``(N, N)`` 0/1 compatibility, any float dtype, or int8 (CPU).
        seeds: ``(S,)`` row indices.

    Returns:
        ``(S, N)`` number of correspondences compatible with both the seed and each
        column, zero where the column is incompatible with the seed; dtype of ``hard``,
        bfloat16 for int8.  The int8 product is exact in int32 and then rounded to
        bfloat16, which is bit for bit what a bfloat16 matmul of the same 0/1 matrix
        returns (float32 accumulation, one rounding), at half the memory and about
        1.3x the speed on AMX CPUs.
    """
    rows = hard.index_select(0, seeds)  # (S, N)
    if hard.dtype == torch.int8:
        counts = torch._int_mm(rows, hard)  # (S, N) int32, exact (< 2**24 as float)
        return counts.to(torch.bfloat16).mul_(rows)  # int -> float -> bf16, one rounding
    return (rows @ hard).mul_(rows)


def consensus_sets(src: torch.Tensor, tgt: torch.Tensor, seeds: torch.Tensor,
                   sc2_rows: torch.Tensor, k1: int, k2: int, d_thr: float) -> torch.Tensor:
    """Two-stage consensus sampling around every seed.

    Stage 1 keeps the ``k1`` correspondences of highest SC2 with the seed; stage 2
    (:func:`consensus_subsets`) keeps the ``k2`` of those that share most compatible
    neighbours with the seed inside the stage-1 set.

    Args:
        src, tgt: ``(N, 3)`` correspondences.
        seeds: ``(S,)`` seed indices.
        sc2_rows: ``(S, N)`` from :func:`second_order_compatibility`.
        k1, k2: set sizes (clipped to N).
        d_thr: compatibility threshold (m).

    Returns:
        ``(S, k2) int64`` correspondence indices per seed.
    """
    first = torch.topk(sc2_rows, min(k1, src.shape[0]), dim=1).indices  # (S, k1)
    return consensus_subsets(src, tgt, seeds, first, k2, d_thr)


def consensus_subsets(src: torch.Tensor, tgt: torch.Tensor, seeds: torch.Tensor,
                      first: torch.Tensor, k2: int, d_thr: float) -> torch.Tensor:
    """Stage 2 of the consensus sampling: of each seed's stage-1 set ``first``, the
    ``k2`` members compatible with the seed that share most compatible neighbours with it
    inside the set.

    Args:
        src, tgt: ``(N, 3)`` correspondences.
        seeds: ``(S,)`` seed indices.
        first: ``(S, k1) int64`` stage-1 sets (the highest SC2 entries per seed).
        k2: set size (clipped to k1).
        d_thr: compatibility threshold (m).

    Returns:
        ``(S, k2) int64`` correspondence indices per seed.
    """
    k2 = min(k2, first.shape[1])
    ps, pt = _gather(src, first), _gather(tgt, first)  # (S, k1, 3)
    local = (torch.cdist(ps, ps) - torch.cdist(pt, pt)).abs_() < d_thr  # (S, k1, k1)
    seed_src, seed_tgt = src.index_select(0, seeds), tgt.index_select(0, seeds)  # (S, 3)
    to_seed = ((ps - seed_src[:, None]).norm(dim=-1)
               - (pt - seed_tgt[:, None]).norm(dim=-1)).abs_() < d_thr  # (S, k1)
    to_seed = to_seed.float()
    shared = (to_seed[:, None, :] @ local.float())[:, 0] * to_seed  # (S, k1)
    second = torch.topk(shared, k2, dim=1).indices  # (S, k2)
    return first.gather(1, second)


def consensus_weights(src_sets: torch.Tensor, tgt_sets: torch.Tensor, d_thr: float,
                      iters: int = 20, tol: float = 0.0) -> torch.Tensor:
    """Weights of each consensus set from the leading eigenvector of its soft matrix.

    Args:
        src_sets, tgt_sets: ``(S, k, 3)`` points of the sets.
        d_thr: compatibility threshold (m).
        iters, tol: power iteration settings (:func:`leading_eigenvector`).

    Returns:
        ``(S, k)`` non-negative weights summing to 1 per set (uniform where the set has
        no compatible pair at all).
    """
    cross = (torch.cdist(src_sets, src_sets) - torch.cdist(tgt_sets, tgt_sets)).abs_()
    soft = (1.0 - cross.square_() / (d_thr * d_thr)).clamp_(min=0.0)  # (S, k, k)
    soft.diagonal(dim1=-2, dim2=-1).zero_()  # self-compatibility says nothing
    w = leading_eigenvector(soft, iters, tol)  # (S, k)
    total = w.sum(dim=1, keepdim=True)  # (S, 1)
    uniform = torch.full_like(w, 1.0 / w.shape[1])
    return torch.where(total > 1e-6, w / total.clamp(min=1e-6), uniform)
