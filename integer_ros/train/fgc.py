"""Feature-Geometry Clustering (FGC, Algorithm 1 of INTEGER): mining pseudo-labels.

Inlier correspondences cluster in feature space around the positive anchor A+ (the mean
correspondence feature of the inliers found so far).  FGC alternates a feature step
(add the unclassified matches that look more like A+ than like A-) and a geometry step
(SC2-PCR on the union splits it into inliers C+ and outliers C-) until the split holds.

All tensors live on the device of the features; nothing here needs a gradient.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch

from integer_ros.config import SC2PCRConfig
from integer_ros.train.config import FGCConfig


@dataclass
class FGCResult:
    """Outcome of one clustering pass over sampled points of P (source) and Q (target).

    Pair rows index the point sets given to :func:`mine`.
    """

    inliers: torch.Tensor  # (K+, 2) int64 (row of P, row of Q): C+
    outliers: torch.Tensor  # (K-, 2) int64: C-
    a_pos: torch.Tensor  # (D,) A+
    a_neg: torch.Tensor  # (D,) A- (zeros when C- is empty)
    T_target_source: torch.Tensor  # (4, 4) float32, maps P into Q
    iterations: int
    seconds: float
    hard: torch.Tensor  # (H, 2) int64: C- pairs with S+ > S-, closest to A+ first


def similarity(anchor: torch.Tensor, fc: torch.Tensor, cos_guard: float) -> torch.Tensor:
    """``S = min(D_E, D_C)`` of correspondence features ``fc (K, D)`` to an anchor.

    ``D_E = 1 - min(||a - f||, 1)``, ``D_C = (cos(a, f) + 1) / 2``.  A direction shorter
    than ``cos_guard`` (A+ of good features is ~0) carries no angle: there ``D_C = 1`` and
    ``S`` falls back to ``D_E``.
    """
    d_e = 1.0 - (fc - anchor).norm(dim=1).clamp(max=1.0)
    na, nf = anchor.norm(), fc.norm(dim=1)
    cos = (fc @ anchor) / (na * nf).clamp(min=1e-12)
    d_c = torch.where((na > cos_guard) & (nf > cos_guard), 0.5 * (cos + 1.0),
                      torch.ones_like(cos))
    return torch.minimum(d_e, d_c)


def _anchors(fp: torch.Tensor, fq: torch.Tensor, corr: torch.Tensor,
             inl: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A+ = mean F_c over C+, A- = mean F_c over C- (divided by |C-|, not |C+|)."""
    fc = fp[corr[:, 0]] - fq[corr[:, 1]]
    zero = fp.new_zeros(fp.shape[1])
    a_pos = fc[inl].mean(0) if inl.any() else zero
    a_neg = fc[~inl].mean(0) if (~inl).any() else zero
    return a_pos, a_neg


def residuals(xyz_p: torch.Tensor, xyz_q: torch.Tensor, corr: torch.Tensor,
              T: torch.Tensor) -> torch.Tensor:
    """``||T p_i - q_j||`` of each pair ``(K,)``."""
    p = xyz_p[corr[:, 0]] @ T[:3, :3].T.to(xyz_p.dtype) + T[:3, 3].to(xyz_p.dtype)
    return (p - xyz_q[corr[:, 1]]).norm(dim=1)


def geometric_split(xyz_p: torch.Tensor, xyz_q: torch.Tensor, corr: torch.Tensor,
                    cfg: SC2PCRConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """SC2-PCR on the correspondences; inlier = residual below the inlier threshold.

    Returns:
        inlier mask ``(K,) bool`` and the pose ``(4, 4) float32`` mapping P into Q.
    """
    from integer_ros.registration.sc2pcr.estimator import estimate_pose

    if len(corr) < 3:
        eye = torch.eye(4, device=xyz_p.device)
        return torch.zeros(len(corr), dtype=torch.bool, device=xyz_p.device), eye
    T, mask = estimate_pose(xyz_p[corr[:, 0]], xyz_q[corr[:, 1]], cfg)
    return mask, T.to(torch.float32)


def _match(fp: torch.Tensor, fq: torch.Tensor, rows_p: torch.Tensor, rows_q: torch.Tensor,
           mode: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Feature matches among the given rows: pairs ``(K, 2)`` and their feature distance."""
    from integer_ros.registration.matching import match_features

    i, j, dist = match_features(fp[rows_p], fq[rows_q], mode=mode)
    return torch.stack([rows_p[i], rows_q[j]], dim=1), dist


def _seeds(fp, fq, mode: str, cfg: FGCConfig) -> torch.Tensor:
    """C0: matches whose unit features have cosine above the threshold.

    At least ``min_seeds`` and at most ``seed_max_ratio`` of all matches, best first: a
    young teacher whose features are all alike must still leave matches to mine.
    """
    corr, dist = _match(fp, fq, torch.arange(len(fp), device=fp.device),
                        torch.arange(len(fq), device=fq.device), mode)
    cos = 1.0 - 0.5 * dist * dist
    n_keep = int((cos > cfg.seed_threshold).sum())
    n_keep = min(max(n_keep, cfg.min_seeds), math.ceil(cfg.seed_max_ratio * len(cos)))
    return corr[torch.topk(cos, min(n_keep, len(cos))).indices]


def _hard_samples(fp, fq, corr, inl, a_pos, a_neg, cos_guard) -> torch.Tensor:
    """Outliers that look like inliers in feature space (S+ > S-), by S+ descending."""
    out = corr[~inl]
    if len(out) == 0 or not inl.any():
        return out
    fc = fp[out[:, 0]] - fq[out[:, 1]]
    s_pos, s_neg = similarity(a_pos, fc, cos_guard), similarity(a_neg, fc, cos_guard)
    hard = torch.nonzero(s_pos > s_neg)[:, 0]
    return out[hard[torch.argsort(s_pos[hard], descending=True, stable=True)]]


@torch.no_grad()
def mine(xyz_p: torch.Tensor, xyz_q: torch.Tensor, fp: torch.Tensor, fq: torch.Tensor,
         cfg: FGCConfig, sc2_cfg: SC2PCRConfig, mode: str = "one_way") -> FGCResult:
    """Pseudo-label mining on sampled points: Algorithm 1, or EYOC's single pass.

    Args:
        xyz_p: ``(N, 3)`` source points.  xyz_q: ``(M, 3)`` target points.
        fp: ``(N, D)`` and fq: ``(M, D)`` teacher (or phi) features of those points.
        cfg: FGC settings; ``cfg.enabled = False`` gives the w/o-FGC ablation: SC2-PCR once
            on all feature matches.
        sc2_cfg: the project's SC2-PCR settings.
        mode: feature matching mode (METHOD.md: one-way).
    """
    t0 = time.perf_counter()
    dev = fp.device
    if cfg.enabled:
        corr = _seeds(fp, fq, mode, cfg)
    else:
        corr, _ = _match(fp, fq, torch.arange(len(fp), device=dev),
                         torch.arange(len(fq), device=dev), mode)
    inl, T = geometric_split(xyz_p, xyz_q, corr, sc2_cfg)
    used_p = torch.zeros(len(fp), dtype=torch.bool, device=dev)
    used_q = torch.zeros(len(fq), dtype=torch.bool, device=dev)
    used_p[corr[:, 0]] = True
    used_q[corr[:, 1]] = True
    iters = 0
    while cfg.enabled and iters < cfg.max_iters and inl.any():
        a_pos, a_neg = _anchors(fp, fq, corr, inl)
        rows_p, rows_q = torch.nonzero(~used_p)[:, 0], torch.nonzero(~used_q)[:, 0]
        if len(rows_p) == 0 or len(rows_q) == 0:
            break
        cand, _ = _match(fp, fq, rows_p, rows_q, mode)  # C_U
        fc = fp[cand[:, 0]] - fq[cand[:, 1]]
        s_pos = similarity(a_pos, fc, cfg.cos_guard)
        s_neg = similarity(a_neg, fc, cfg.cos_guard) if (~inl).any() else \
            torch.full_like(s_pos, -math.inf)
        ok = torch.nonzero(s_pos > s_neg)[:, 0]
        if len(ok) == 0:
            break
        k = min(len(ok), math.ceil(cfg.top_ratio * len(cand)))
        new = cand[ok[torch.topk(s_pos[ok], k).indices]]
        corr = torch.cat([corr, new])
        used_p[new[:, 0]] = True
        used_q[new[:, 1]] = True
        n_pos, n_neg = int(inl.sum()), int((~inl).sum())
        inl, T = geometric_split(xyz_p, xyz_q, corr, sc2_cfg)
        iters += 1
        if int(inl.sum()) == n_pos or int((~inl).sum()) == n_neg:
            break
    a_pos, a_neg = _anchors(fp, fq, corr, inl)
    hard = _hard_samples(fp, fq, corr, inl, a_pos, a_neg, cfg.cos_guard)
    return FGCResult(corr[inl], corr[~inl], a_pos, a_neg, T, iters,
                     time.perf_counter() - t0, hard)


# --------------------------------------------------------------------------- labels

def _choice(n: int, k: int, gen: torch.Generator) -> torch.Tensor:
    return torch.randperm(n, generator=gen)[:k] if n > k else torch.arange(n)


@torch.no_grad()
def nn_pairs(xyz_p: torch.Tensor, xyz_q: torch.Tensor, T: torch.Tensor, radius: float,
             rows: torch.Tensor, chunk: int = 2048) -> torch.Tensor:
    """Nearest Q point of each P row under ``T``, kept within ``radius``: ``(K, 2)``."""
    out = []
    for start in range(0, len(rows), chunk):
        r = rows[start:start + chunk]
        p = xyz_p[r] @ T[:3, :3].T + T[:3, 3]
        d, j = torch.cdist(p, xyz_q).min(dim=1)
        keep = d < radius
        out.append(torch.stack([r[keep], j[keep]], 1))
    return torch.cat(out) if out else torch.zeros(0, 2, dtype=torch.int64, device=xyz_p.device)


def dense_labels(inliers: torch.Tensor, xyz_p: torch.Tensor, xyz_q: torch.Tensor,
                 T: torch.Tensor, cfg: FGCConfig, gen: torch.Generator) -> torch.Tensor:
    """Keep ``n_c`` pseudo-labels: subsample C+ above, top up by NN under T below.

    ``inliers`` index ``xyz_p`` / ``xyz_q`` (the full keypoint sets).  Fewer than
    ``cfg.min_inliers`` inliers mean the pose is not trusted: no labels.
    """
    n_c = cfg.num_labels
    if len(inliers) < cfg.min_inliers:  # no pose to trust: no labels rather than guesses
        return inliers[:0]
    if len(inliers) >= n_c:
        return inliers[_choice(len(inliers), n_c, gen).to(inliers.device)]
    free = torch.ones(len(xyz_p), dtype=torch.bool)
    free[inliers[:, 0].cpu()] = False
    rows = torch.nonzero(free)[:, 0]
    rows = rows[_choice(len(rows), 2 * (n_c - len(inliers)), gen)].to(xyz_p.device)
    extra = nn_pairs(xyz_p, xyz_q, T, cfg.label_radius, rows)[: n_c - len(inliers)]
    return torch.cat([inliers, extra])


def sparse_labels(xyz_p: torch.Tensor, xyz_q: torch.Tensor, T: torch.Tensor,
                  cfg: FGCConfig, gen: torch.Generator) -> torch.Tensor:
    """C^ on the sparse views: NN under T within ``label_radius``, ``n_c`` of them."""
    rows = _choice(len(xyz_p), 2 * cfg.num_labels, gen).to(xyz_p.device)
    return nn_pairs(xyz_p, xyz_q, T, cfg.label_radius, rows)[: cfg.num_labels]
