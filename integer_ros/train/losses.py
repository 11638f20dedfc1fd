"""Training losses (torch, device agnostic): L_reg, InfoNCE, ABCont.

Features are the backbone's L2-normalised descriptors.  A *correspondence feature* is
the difference ``F_c = F_P[i] - F_Q[j]`` (METHOD.md); an inlier's is near zero, so the
contrastive terms on correspondence features score by negative Euclidean distance over
a temperature (cosine is undefined at zero).  With distances in [0, 2], PointContrast's
temperature 0.07 gives the same logit range as its dot products in [-1, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from integer_ros.train.config import RegLossConfig

_EPS = 1e-9  # inside sqrt: a zero distance keeps a finite gradient


@dataclass
class RegLoss:
    """Hardest-contrastive loss and its two parts (scalar tensors)."""

    total: torch.Tensor
    pos: torch.Tensor
    neg: torch.Tensor


def _dist(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``(N, M)`` Euclidean distances with a gradient that stays finite at zero."""
    sq = (x * x).sum(1, keepdim=True) - 2.0 * x @ y.T + (y * y).sum(1)
    return sq.clamp(min=0.0).add(_EPS).sqrt()


def _choice(n: int, k: int, gen: torch.Generator) -> torch.Tensor:
    """``min(n, k)`` distinct indices of ``range(n)``, drawn on the CPU (device-stable)."""
    return torch.randperm(n, generator=gen)[:k] if n > k else torch.arange(n)


def _is_pair(keys_sorted: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
    """Membership of each ``query`` key in the sorted positive keys."""
    if len(keys_sorted) == 0:
        return torch.zeros_like(query, dtype=torch.bool)
    pos = torch.searchsorted(keys_sorted, query).clamp_(max=len(keys_sorted) - 1)
    return keys_sorted[pos] == query


def hardest_contrastive(f0: torch.Tensor, f1: torch.Tensor, pairs: torch.Tensor,
                        cfg: RegLossConfig, gen: torch.Generator) -> RegLoss:
    """FCGF's hardest-contrastive loss on positive pairs ``pairs``.

    Positive term ``mean relu(||f0_i - f1_j||^2 - pos_margin)``; for each positive the
    hardest negative is searched in a random pool of ``num_hn`` points of the other cloud
    (pairs that are themselves positives excluded) and scored ``relu(neg_margin - d)^2``.

    Args:
        f0: ``(N, D)`` features of cloud 0.  f1: ``(M, D)`` features of cloud 1.
        pairs: ``(K, 2) int64`` positive (row of f0, row of f1) pairs, on f0's device.
        cfg: margins and sample sizes.
        gen: CPU generator for the positive sample and the negative pools.
    """
    zero = f0.sum() * 0.0
    if len(pairs) == 0 or len(f0) == 0 or len(f1) == 0:
        return RegLoss(zero, zero, zero)
    dev = f0.device
    m = len(f1)
    keys = torch.sort(pairs[:, 0] * m + pairs[:, 1]).values
    sel = pairs[_choice(len(pairs), cfg.num_pos, gen).to(dev)]  # (P, 2)
    pool0 = _choice(len(f0), cfg.num_hn, gen).to(dev)  # (H0,)
    pool1 = _choice(m, cfg.num_hn, gen).to(dev)  # (H1,)
    a, b = f0[sel[:, 0]], f1[sel[:, 1]]  # (P, D)
    pos = F.relu((a - b).pow(2).sum(1) - cfg.pos_margin).mean()
    d01 = _dist(a, f1[pool1])  # (P, H1): anchors of cloud 0 against a pool of cloud 1
    d10 = _dist(b, f0[pool0])  # (P, H0)
    big = torch.finfo(d01.dtype).max
    d01 = d01.masked_fill(_is_pair(keys, sel[:, :1] * m + pool1[None, :]), big)
    d10 = d10.masked_fill(_is_pair(keys, pool0[None, :] * m + sel[:, 1:]), big)
    neg0 = F.relu(cfg.neg_margin - d01.min(1).values).pow(2).mean()
    neg1 = F.relu(cfg.neg_margin - d10.min(1).values).pow(2).mean()
    neg = 0.5 * (neg0 + neg1)
    return RegLoss(pos + neg, pos, neg)


def radius_pairs(xyz0: torch.Tensor, xyz1: torch.Tensor, radius: float,
                 max_query: int, gen: torch.Generator, chunk: int = 1024) -> torch.Tensor:
    """All (i, j) with ``||xyz0_i - xyz1_j|| < radius`` for a seeded sample of rows i.

    Args:
        xyz0: ``(N, 3)`` query points already in cloud 1's frame.
        xyz1: ``(M, 3)`` points of cloud 1.
        max_query: rows of ``xyz0`` searched (a random subset bounds the cost).

    Returns:
        ``(K, 2) int64`` pairs on ``xyz0``'s device.
    """
    rows = _choice(len(xyz0), max_query, gen).to(xyz0.device)
    out = []
    for start in range(0, len(rows), chunk):
        r = rows[start:start + chunk]
        hit = torch.cdist(xyz0[r], xyz1) < radius  # (c, M)
        i, j = torch.nonzero(hit, as_tuple=True)
        out.append(torch.stack([r[i], j], 1))
    return torch.cat(out) if out else torch.zeros(0, 2, dtype=torch.int64, device=xyz0.device)


def positives_from_transform(xyz0: torch.Tensor, xyz1: torch.Tensor,
                             T_1_0: torch.Tensor, voxel_size: float, cfg: RegLossConfig,
                             gen: torch.Generator) -> torch.Tensor:
    """Known-transform positives: cloud-1 points within ``pos_radius_voxels * voxel``.

    ``T_1_0`` maps cloud 0 into cloud 1 (``(4, 4)``, same device).  Four times
    ``num_pos`` query rows leave enough pairs for the sample after the overlap cut.
    """
    moved = xyz0 @ T_1_0[:3, :3].T.to(xyz0.dtype) + T_1_0[:3, 3].to(xyz0.dtype)
    return radius_pairs(moved, xyz1, cfg.pos_radius_voxels * voxel_size, 4 * cfg.num_pos, gen)


def info_nce(pos_logit: torch.Tensor, neg_logits: torch.Tensor) -> torch.Tensor:
    """Mean of ``-log softmax`` of the positive: ``pos_logit (P,)``, ``neg_logits (P, H)``."""
    logits = torch.cat([pos_logit[:, None], neg_logits], dim=1)
    target = torch.zeros(len(logits), dtype=torch.int64, device=logits.device)
    return F.cross_entropy(logits, target)


def anchor_push_loss(anchor: torch.Tensor, pos: torch.Tensor, hard: torch.Tensor,
                     temperature: float) -> torch.Tensor:
    """PBSA's InfoNCE with the positive anchor as the query.

    Each inlier correspondence feature ``pos (P, D)`` is the positive of ``A+``; the hard
    samples ``hard (H, D)`` are its negatives, so they are pushed away from ``A+``.  The
    anchor carries no gradient.
    """
    a = anchor.detach()[None, :]
    lp = -_dist(pos, a)[:, 0] / temperature  # (P,)
    ln = -_dist(hard, a)[:, 0] / temperature  # (H,)
    return info_nce(lp, ln[None, :].expand(len(lp), -1))


def anchor_corr_loss(pos: torch.Tensor, neg: torch.Tensor, a_pos: torch.Tensor,
                     a_neg: torch.Tensor, temperature: float) -> torch.Tensor:
    """ABCont's L_corr: InfoNCE of each positive correspondence feature.

    For each of ``pos (P, D)`` the positive key is the universal inlier ``A+``; its
    negatives are ``neg (H, D)`` and the universal outlier ``A-``.  Both anchors are
    stop-gradient; the sampled correspondence features keep theirs.
    """
    lp = -_dist(pos, a_pos.detach()[None, :])[:, 0] / temperature  # (P,)
    keys = torch.cat([neg, a_neg.detach()[None, :]])  # (H + 1, D)
    return info_nce(lp, -_dist(pos, keys) / temperature)
