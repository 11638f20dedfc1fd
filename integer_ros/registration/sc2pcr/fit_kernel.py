"""SC2-PCR's seeds and hypotheses compiled (numba): the non-maximum suppression that picks
the seeds, and in one pass each seed's weighted rigid fit and its inlier count over all
correspondences.

The suppression walks the points in order of x (a point's rivals lie within the radius
in x); the torch code builds a hash grid's candidate pairs with a dozen tensor passes.

The torch code (:func:`~integer_ros.registration.sc2pcr.pose_fit.weighted_kabsch`, then
:func:`~integer_ros.registration.sc2pcr.pose_fit.count_inliers`) runs a batched 3 x 3
SVD and a blocked ``(S, 15) @ (15, N)`` expansion; at the register node's 1500
correspondences and a few hundred seeds that is a fifth of the estimator's time, mostly
per-call overhead. Here one parallel loop over the seeds fits each set by Horn's
quaternion method (the largest eigenvector of a 4 x 4 symmetric matrix, by Jacobi
rotations) and counts its inliers with direct residuals. Same optimum, two differences:

- the rotation is the one of the SVD with its reflection fix wherever that optimum is
  unique (a set that spans at least a plane); for a set on one line both methods pick
  one of the equally good rotations about it, not necessarily the same;
- residuals are direct differences in float64 (the torch count expands the squared
  norm in float32), so a correspondence within rounding of the threshold may count the
  other way.
"""

from __future__ import annotations

import numpy as np
import torch

from integer_ros.compiled import threads
from integer_ros.registration.sc2pcr import bits

AVAILABLE = bits.AVAILABLE
_SWEEPS = 30  # Jacobi sweeps at most; a 4 x 4 matrix converges in 5-8

if AVAILABLE:
    import numba

    from integer_ros.registration.sc2pcr.bits import _jit, _pjit

    @_jit
    def _largest_eigenvector(n: np.ndarray, vec: np.ndarray, out: np.ndarray) -> None:
        """The unit eigenvector of the largest eigenvalue of the symmetric 4 x 4 ``n``
        (destroyed) into ``out``; ``vec`` is 4 x 4 scratch (cyclic Jacobi)."""
        for i in range(4):
            for j in range(4):
                vec[i, j] = 1.0 if i == j else 0.0
        for _ in range(_SWEEPS):
            off = 0.0
            for p in range(3):
                for q in range(p + 1, 4):
                    off += n[p, q] * n[p, q]
            if off < 1e-30:
                break
            for p in range(3):
                for q in range(p + 1, 4):
                    if abs(n[p, q]) < 1e-300:
                        continue
                    theta = (n[q, q] - n[p, p]) / (2.0 * n[p, q])
                    t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                    c = 1.0 / np.sqrt(t * t + 1.0)
                    s = t * c
                    for k in range(4):  # columns p, q of n
                        nkp, nkq = n[k, p], n[k, q]
                        n[k, p] = c * nkp - s * nkq
                        n[k, q] = s * nkp + c * nkq
                    for k in range(4):  # rows p, q
                        npk, nqk = n[p, k], n[q, k]
                        n[p, k] = c * npk - s * nqk
                        n[q, k] = s * npk + c * nqk
                    for k in range(4):
                        vkp, vkq = vec[k, p], vec[k, q]
                        vec[k, p] = c * vkp - s * vkq
                        vec[k, q] = s * vkp + c * vkq
        best = 0
        for i in range(1, 4):
            if n[i, i] > n[best, best]:
                best = i
        for k in range(4):
            out[k] = vec[k, best]

    @_jit
    def _fit(c, member, weight, T, n, vec, q):
        """Weighted rigid fit ``tgt ~ R src + t`` of one set into the 4 x 4 ``T``."""
        k = member.shape[0]
        total = 0.0
        for a in range(k):
            total += max(float(weight[a]), 0.0)
        total = max(total, 1e-12)
        ca = np.zeros(3)
        cb = np.zeros(3)
        for a in range(k):
            w = max(float(weight[a]), 0.0) / total
            for d in range(3):
                ca[d] += w * c[d, member[a]]
                cb[d] += w * c[3 + d, member[a]]
        s = np.zeros((3, 3))  # s[i, j] = sum w (a_i - ca_i) (b_j - cb_j)
        for a in range(k):
            w = max(float(weight[a]), 0.0) / total
            for i in range(3):
                ai = c[i, member[a]] - ca[i]
                for j in range(3):
                    s[i, j] += w * ai * (c[3 + j, member[a]] - cb[j])
        sxx, sxy, sxz = s[0, 0], s[0, 1], s[0, 2]
        syx, syy, syz = s[1, 0], s[1, 1], s[1, 2]
        szx, szy, szz = s[2, 0], s[2, 1], s[2, 2]
        n[0, 0] = sxx + syy + szz
        n[0, 1] = n[1, 0] = syz - szy
        n[0, 2] = n[2, 0] = szx - sxz
        n[0, 3] = n[3, 0] = sxy - syx
        n[1, 1] = sxx - syy - szz
        n[1, 2] = n[2, 1] = sxy + syx
        n[1, 3] = n[3, 1] = szx + sxz
        n[2, 2] = -sxx + syy - szz
        n[2, 3] = n[3, 2] = syz + szy
        n[3, 3] = -sxx - syy + szz
        _largest_eigenvector(n, vec, q)
        w0, x, y, z = q[0], q[1], q[2], q[3]
        norm = np.sqrt(w0 * w0 + x * x + y * y + z * z)
        w0, x, y, z = w0 / norm, x / norm, y / norm, z / norm
        T[0, 0] = w0 * w0 + x * x - y * y - z * z
        T[0, 1] = 2.0 * (x * y - w0 * z)
        T[0, 2] = 2.0 * (x * z + w0 * y)
        T[1, 0] = 2.0 * (x * y + w0 * z)
        T[1, 1] = w0 * w0 - x * x + y * y - z * z
        T[1, 2] = 2.0 * (y * z - w0 * x)
        T[2, 0] = 2.0 * (x * z - w0 * y)
        T[2, 1] = 2.0 * (y * z + w0 * x)
        T[2, 2] = w0 * w0 - x * x - y * y + z * z
        for i in range(3):
            T[i, 3] = cb[i] - (T[i, 0] * ca[0] + T[i, 1] * ca[1] + T[i, 2] * ca[2])
            T[3, i] = 0.0
        T[3, 3] = 1.0

    @_jit
    def _count(c, T, thr2) -> int:
        m = c.shape[1]
        count = 0
        for j in range(m):
            sq = 0.0
            for i in range(3):
                r = (T[i, 0] * c[0, j] + T[i, 1] * c[1, j] + T[i, 2] * c[2, j] + T[i, 3]
                     - c[3 + i, j])
                sq += r * r
            if sq < thr2:
                count += 1
        return count

    @_pjit
    def _hypotheses(c, members, weights, thr2, hyps, counts):
        for s in numba.prange(members.shape[0]):
            n = np.empty((4, 4))
            vec = np.empty((4, 4))
            q = np.empty(4)
            _fit(c, members[s], weights[s], hyps[s], n, vec, q)
            counts[s] = _count(c, hyps[s], thr2)


if AVAILABLE:

    @_jit
    def _beaten(p, s, order, radius, out):
        """``out[i]``: a point closer than ``radius`` to point ``i`` scores higher. The
        points in ``order`` of x: each one's candidates lie within ``radius`` in x."""
        n = order.shape[0]
        r2 = radius * radius
        for a in range(n):
            i = order[a]
            hit = False
            for step in (1, -1):
                b = a + step
                while 0 <= b < n and abs(p[order[b], 0] - p[i, 0]) < radius and not hit:
                    j = order[b]
                    if s[j] > s[i]:
                        dx = p[i, 0] - p[j, 0]
                        dy = p[i, 1] - p[j, 1]
                        dz = p[i, 2] - p[j, 2]
                        hit = dx * dx + dy * dy + dz * dz < r2
                    b += step
            out[i] = hit


def beaten(points: torch.Tensor, scores: torch.Tensor, radius: float) -> torch.Tensor:
    """``(N,) bool``: some point closer than ``radius`` has a strictly higher score (what
    :func:`~integer_ros.registration.sc2pcr.estimator.select_seeds` suppresses).

    Args:
        points: ``(N, 3)`` float32 CPU points.
        scores: ``(N,)`` float32 scores.
        radius: suppression radius (m).
    """
    p = np.ascontiguousarray(points.numpy(), dtype=np.float32)
    out = np.zeros(len(p), np.bool_)
    if len(p):
        _beaten(p, np.ascontiguousarray(scores.numpy(), dtype=np.float32),
                np.argsort(p[:, 0], kind="stable"), np.float32(radius), out)
    return torch.from_numpy(out)


def hypotheses(src: torch.Tensor, tgt: torch.Tensor, members: torch.Tensor,
               weights: torch.Tensor, inlier_threshold: float
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """Each seed's weighted fit and its inlier count over all correspondences.

    What :func:`~integer_ros.registration.sc2pcr.pose_fit.weighted_kabsch` on the sets
    followed by :func:`~integer_ros.registration.sc2pcr.pose_fit.count_inliers` return
    (see the module's note on line-like sets and rounding).

    Args:
        src, tgt: ``(N, 3)`` float32 CPU correspondences (centred).
        members: ``(S, k) int64`` each seed's consensus set.
        weights: ``(S, k)`` non-negative weights.
        inlier_threshold: residual below which a correspondence counts (m).

    Returns:
        ``(S, 4, 4) float64`` ``T_target_source`` and ``(S,) int64`` inlier counts.
    """
    s = len(members)
    hyps = np.empty((s, 4, 4), np.float64)
    counts = np.empty(s, np.int64)
    _hypotheses(bits.columns(src, tgt), np.ascontiguousarray(members.numpy(), dtype=np.int64),
                np.ascontiguousarray(weights.numpy(), dtype=np.float32),
                float(inlier_threshold) ** 2, hyps, counts)
    return torch.from_numpy(hyps), torch.from_numpy(counts)


def warm_up() -> None:
    """Compile (or load from the disk cache) the kernel on a tiny input."""
    if not AVAILABLE:
        return
    points = torch.rand(8, 3)
    with threads(1):
        hypotheses(points, points, torch.arange(6).reshape(2, 3), torch.ones(2, 3), 0.6)
        beaten(points, points[:, 0], 0.6)
