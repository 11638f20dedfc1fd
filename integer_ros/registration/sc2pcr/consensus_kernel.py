"""Stage 2 of SC2-PCR's consensus sampling and the sets' weights, one seed at a time
(numba).

The torch code (:func:`~integer_ros.registration.sc2pcr.compatibility.consensus_subsets`
and :func:`~integer_ros.registration.sc2pcr.compatibility.consensus_weights`) runs these
as batched ``(S, k1, k1)`` tensor passes: a dozen small kernels over 1000 seeds, each
writing its temporaries to memory.  Here one parallel loop over the seeds does it all in
a seed's own ``k1 x k1`` scratch, which stays in L1.  Same arithmetic, with three
differences:

- distances are direct differences (``torch.cdist`` of more than 25 points takes a matmul
  expansion that rounds), so a pair whose distance difference is within float32 rounding
  of ``d_thr`` may fall the other way;
- the power iteration stops per seed (the batched one stops when every seed has
  converged), so weights agree to the tolerance, and exactly with ``tol = 0``;
- among equal shared-neighbour counts the earlier member of the stage-1 set is kept
  (``torch.topk`` leaves that order open).
"""

from __future__ import annotations

import numpy as np
import torch

from integer_ros.compiled import threads
from integer_ros.registration.sc2pcr import bits

AVAILABLE = bits.AVAILABLE

if AVAILABLE:
    import numba

    from integer_ros.registration.sc2pcr.bits import _jit, _pjit

    @_jit
    def _dist(c: np.ndarray, a: int, b: int, o: int) -> float:
        """``|p_a - p_b|`` of the points in rows ``o .. o + 2`` of ``c`` (structure of
        arrays: x, y, z rows)."""
        dx = c[o, a] - c[o, b]
        dy = c[o + 1, a] - c[o + 1, b]
        dz = c[o + 2, a] - c[o + 2, b]
        return np.sqrt(dx * dx + dy * dy + dz * dz)

    @_jit
    def _compat(c: np.ndarray, a: int, b: int) -> float:
        """``| |x_a - x_b| - |y_a - y_b| |`` of correspondences ``a`` and ``b``."""
        return abs(_dist(c, a, b, 0) - _dist(c, a, b, 3))

    @_jit
    def _subset(c, seed, first, k2, d_thr, member, local, to_seed, shared):
        """Stage 2 for one seed: ``member`` gets the ``k2`` stage-1 entries compatible
        with the seed that share most compatible neighbours with it in the set."""
        k1 = first.shape[0]
        for a in range(k1):
            to_seed[a] = 1.0 if _compat(c, first[a], seed) < d_thr else 0.0
            local[a, a] = 1.0  # |0 - 0| < d_thr
            for b in range(a + 1, k1):
                v = 1.0 if _compat(c, first[a], first[b]) < d_thr else 0.0
                local[a, b] = v
                local[b, a] = v
        for a in range(k1):
            total = 0.0
            for b in range(k1):
                total += to_seed[b] * local[b, a]
            shared[a] = total * to_seed[a]
        # the k2 largest, earlier entries first among equal counts (selection by passes:
        # k2 and k1 are tens)
        for r in range(k2):
            best = -1
            for a in range(k1):
                if shared[a] >= 0.0 and (best < 0 or shared[a] > shared[best]):
                    best = a
            member[r] = first[best]
            shared[best] = -1.0

    @_jit
    def _weights(c, member, inv_thr2, iters, tol, soft, v, nxt, out):
        """Leading-eigenvector weights of one set's soft compatibility, summing to 1."""
        k = member.shape[0]
        for a in range(k):
            soft[a, a] = 0.0  # self-compatibility says nothing
            for b in range(a + 1, k):
                d = _compat(c, member[a], member[b])
                s = max(1.0 - d * d * inv_thr2, 0.0)
                soft[a, b] = s
                soft[b, a] = s
        start = 1.0 / np.sqrt(k)
        for a in range(k):
            v[a] = start
        for _ in range(iters):
            norm = 0.0
            for a in range(k):
                total = 0.0
                for b in range(k):
                    total += soft[a, b] * v[b]
                nxt[a] = total
                norm += total * total
            norm = np.sqrt(norm) + 1e-6
            moved = 0.0
            top = 0.0
            for a in range(k):
                nxt[a] /= norm
                moved = max(moved, abs(nxt[a] - v[a]))
                top = max(top, abs(nxt[a]))
                v[a] = nxt[a]
            if tol > 0 and moved <= tol * top:
                break
        total = 0.0
        for a in range(k):
            total += v[a]
        for a in range(k):
            out[a] = v[a] / max(total, 1e-6) if total > 1e-6 else 1.0 / k

    @_pjit
    def _consensus(c, seeds, first, k2, d_thr, iters, tol, members, weights):
        s, k1 = first.shape
        inv = 1.0 / (d_thr * d_thr)
        for i in numba.prange(s):
            local = np.empty((k1, k1), np.float32)
            to_seed = np.empty(k1, np.float32)
            shared = np.empty(k1, np.float32)
            _subset(c, seeds[i], first[i], k2, d_thr, members[i], local, to_seed, shared)
            soft = np.empty((k2, k2), np.float32)
            v = np.empty(k2, np.float32)
            nxt = np.empty(k2, np.float32)
            _weights(c, members[i], inv, iters, tol, soft, v, nxt, weights[i])


def consensus(src: torch.Tensor, tgt: torch.Tensor, seeds: torch.Tensor, first: torch.Tensor,
              k2: int, d_thr: float, iters: int, tol: float
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """Each seed's consensus set and its weights from its stage-1 set.

    What :func:`~integer_ros.registration.sc2pcr.compatibility.consensus_subsets`
    followed by :func:`~integer_ros.registration.sc2pcr.compatibility.consensus_weights`
    return (see the module's note on rounding, ties and the stopping rule).

    Args:
        src, tgt: ``(N, 3)`` float32 CPU correspondences (centred).
        seeds: ``(S,) int64`` seed indices.
        first: ``(S, k1) int64`` stage-1 sets.
        k2: set size (clipped to k1).
        d_thr: compatibility threshold (m).
        iters, tol: power iteration settings.

    Returns:
        ``(S, k2) int64`` members and ``(S, k2) float32`` weights (rows sum to 1).
    """
    s, k1 = first.shape
    k2 = min(k2, k1)
    cols = bits.columns(src, tgt)
    members = np.empty((s, k2), np.int64)
    weights = np.empty((s, k2), np.float32)
    _consensus(cols, np.ascontiguousarray(seeds.numpy(), dtype=np.int64),
               np.ascontiguousarray(first.numpy(), dtype=np.int64), k2, np.float32(d_thr),
               int(iters), float(tol), members, weights)
    return torch.from_numpy(members), torch.from_numpy(weights)


def warm_up() -> None:
    """Compile (or load from the disk cache) the kernel on a tiny input."""
    if not AVAILABLE:
        return
    points = torch.rand(8, 3)
    with threads(1):
        consensus(points, points, torch.arange(2), torch.zeros(2, 4, dtype=torch.int64) + 1,
                  3, 0.6, 20, 1e-4)
