"""Rigid fits of SC2-PCR: batched weighted Kabsch, residuals, inlier counts, refinement.

Torch, device agnostic; transforms are ``(4, 4)`` ``T_target_source`` (source points
mapped into the target frame).
"""

from __future__ import annotations

import torch

# Hypotheses x correspondences per block of count_inliers: 64 K elements (the four
# passes of a block stay in L1/L2) measured 1.9x faster than 1 M at 1600 x 8000.
_BLOCK_ELEMENTS = 1 << 16


def weighted_kabsch(src: torch.Tensor, tgt: torch.Tensor,
                    weights: torch.Tensor | None = None) -> torch.Tensor:
    """Least-squares rigid transforms ``tgt ~ R src + t`` for a batch of point sets.

    Args:
        src, tgt: ``(B, K, 3)`` or ``(K, 3)`` matched points.
        weights: ``(B, K)`` / ``(K,)`` non-negative weights; uniform when None.

    Returns:
        ``(B, 4, 4)`` (or ``(4, 4)``) float64 ``T_target_source``; proper rotations
        (det +1) thanks to the reflection fix.
    """
    single = src.ndim == 2
    a = src.to(torch.float64).reshape(-1, src.shape[-2], 3)  # (B, K, 3)
    b = tgt.to(torch.float64).reshape(-1, tgt.shape[-2], 3)
    if weights is None:
        w = torch.ones(a.shape[:2], dtype=torch.float64, device=a.device)
    else:
        w = weights.to(torch.float64).reshape(a.shape[:2])  # (B, K)
    w = w / w.sum(dim=1, keepdim=True).clamp(min=1e-12)
    ca = (w[..., None] * a).sum(dim=1)  # (B, 3)
    cb = (w[..., None] * b).sum(dim=1)
    H = (a - ca[:, None]).transpose(1, 2) @ (w[..., None] * (b - cb[:, None]))  # (B, 3, 3)
    T = _rigid_from_covariance(H, ca, cb)
    return T[0] if single else T


def _rigid_from_covariance(H: torch.Tensor, ca: torch.Tensor, cb: torch.Tensor) -> torch.Tensor:
    """``(B, 4, 4)`` float64 ``b ~ R a + t`` from the weighted cross-covariances
    ``(B, 3, 3)`` and the weighted centroids ``(B, 3)`` (Kabsch, no reflection)."""
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.transpose(1, 2)
    fix = torch.ones(len(H), 3, dtype=torch.float64, device=H.device)  # (B, 3)
    fix[:, 2] = torch.sign(torch.linalg.det(V @ U.transpose(1, 2)))
    fix[fix == 0] = 1.0
    R = (V * fix[:, None, :]) @ U.transpose(1, 2)  # (B, 3, 3)
    T = torch.eye(4, dtype=torch.float64, device=H.device).repeat(len(H), 1, 1)
    T[:, :3, :3] = R
    T[:, :3, 3] = cb - (R @ ca[..., None])[..., 0]
    return T


def residuals(T: torch.Tensor, src: torch.Tensor, tgt: torch.Tensor) -> torch.Tensor:
    """``(N,)`` distances ``|R src + t - tgt|`` under one ``(4, 4)`` transform."""
    T = T.to(src.dtype)
    return torch.linalg.vector_norm(src @ T[:3, :3].T + T[:3, 3] - tgt, dim=1)


def _expanded_points(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The correspondences' side of ``|R a + t - b|^2`` expanded: ``(N, 15)`` products
    ``b_i a_j``, ``a``, ``b``, and ``(N,)`` ``|a|^2 + |b|^2``."""
    feats = torch.cat([(b[:, :, None] * a[:, None, :]).reshape(-1, 9), a, b], dim=1)
    return feats, (a * a).sum(dim=1) + (b * b).sum(dim=1)


def _expanded_poses(R: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The poses' side: ``(B, 15)`` coefficients of :func:`_expanded_points`' columns and
    ``(B, 1)`` ``|t|^2``; ``sq = base + coef @ feats.T + t_sq``."""
    coef = torch.cat([-2.0 * R.reshape(-1, 9), 2.0 * (R.transpose(1, 2) @ t[..., None])[..., 0],
                      -2.0 * t], dim=1)
    return coef, (t * t).sum(dim=1, keepdim=True)


def count_inliers(T: torch.Tensor, src: torch.Tensor, tgt: torch.Tensor,
                  threshold: float) -> torch.Tensor:
    """Inliers of many hypotheses at once, ``(B,) int64`` residuals below ``threshold``.

    ``|R a + t - b|^2`` is expanded into one ``(B, 15) @ (15, N)`` matmul, so no
    ``(B, N, 3)`` tensor is built.  Centre the points first: the expansion loses float32
    precision far from the origin.
    """
    T = T.to(src.dtype)
    R, t = T[:, :3, :3], T[:, :3, 3]  # (B, 3, 3), (B, 3)
    feats, base = _expanded_points(src, tgt)  # (N, 15), (N,)
    coef, t_sq = _expanded_poses(R, t)  # (B, 15), (B, 1)
    thr_sq = threshold * threshold
    rows = max(1, _BLOCK_ELEMENTS // max(1, len(src)))
    counts = []
    for r0 in range(0, len(T), rows):
        sq = torch.addmm(base, coef[r0:r0 + rows], feats.T).add_(t_sq[r0:r0 + rows])  # (b, N)
        counts.append((sq < thr_sq).sum(dim=1))
    return torch.cat(counts)


def refine_pose(T: torch.Tensor, src: torch.Tensor, tgt: torch.Tensor, threshold: float,
                iters: int) -> torch.Tensor:
    """Iteratively re-fit ``T`` on its inliers with weights ``1 / (1 + (r / thr)^2)``.

    Stops when the inlier count under ``threshold`` holds (or falls below 3).

    Args:
        T: ``(4, 4)`` initial transform.
        src, tgt: ``(N, 3)`` correspondences.
        threshold: inlier radius of the refinement (m).
        iters: at most this many re-fits.

    Returns:
        ``(4, 4) float64`` refined transform.
    """
    T = T.to(torch.float64)
    previous = -1
    for _ in range(iters):
        r = residuals(T, src, tgt)  # (N,)
        inl = r < threshold
        count = int(inl.sum())
        if count == previous or count < 3:
            break
        previous = count
        w = 1.0 / (1.0 + (r[inl] / threshold) ** 2)
        T = weighted_kabsch(src[inl], tgt[inl], w)
    return T


def refine_poses(T: torch.Tensor, src: torch.Tensor, tgt: torch.Tensor, threshold: float,
                 iters: int) -> torch.Tensor:
    """:func:`refine_pose` of many transforms of the same correspondences at once.

    Each pose is re-fitted as :func:`refine_pose` re-fits it, and stops where it would
    (its inlier count holds or falls below 3), but all poses still moving share one
    pass per iteration of float64 matrix products: the squared residuals as in
    :func:`count_inliers` (``(M, 15) @ (15, N)``; the weights ``1 / (1 + r^2 / thr^2)``
    need no root) and the weighted cross-covariances as ``(M, N) @ (N, 9)``, so no
    ``(M, N, 3)`` tensor is built.

    Args:
        T: ``(B, 4, 4)`` initial transforms.
        src, tgt: ``(N, 3)`` correspondences (centred: the squares are expanded).
        threshold: inlier radius of the refinement (m).
        iters: at most this many re-fits of each.

    Returns:
        ``(B, 4, 4) float64`` refined transforms.
    """
    T = T.to(torch.float64).clone()
    if len(T) == 0:
        return T
    a, b = src.to(torch.float64), tgt.to(torch.float64)  # (N, 3)
    feats, base = _expanded_points(a, b)  # (N, 15), (N,); its first 9 columns b_i a_j
    thr_sq = threshold * threshold
    previous = torch.full((len(T),), -1, dtype=torch.int64, device=T.device)
    moving = torch.arange(len(T), device=T.device)
    for _ in range(iters):
        coef, t_sq = _expanded_poses(T[moving, :3, :3], T[moving, :3, 3])  # (M, 15), (M, 1)
        sq = torch.addmm(base, coef, feats.T).add_(t_sq)  # (M, N)
        inl = sq < thr_sq
        count = inl.sum(dim=1)  # (M,)
        go = (count != previous[moving]) & (count >= 3)
        previous[moving] = count
        moving, sq, inl = moving[go], sq[go], inl[go]
        if len(moving) == 0:
            break
        w = torch.where(inl, 1.0 / (1.0 + sq / thr_sq), 0.0)
        w = w / w.sum(dim=1, keepdim=True)  # (M, N), >= 3 inliers each
        ca, cb = w @ a, w @ b  # (M, 3)
        # sum_n w a_i b_j: the weighted b_i a_j products, transposed
        H = (w @ feats[:, :9]).reshape(-1, 3, 3).transpose(1, 2) - ca[:, :, None] * cb[:, None, :]
        T[moving] = _rigid_from_covariance(H, ca, cb)
    return T
