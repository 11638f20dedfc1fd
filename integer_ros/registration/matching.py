"""Feature matching between the points of two scans (torch, device agnostic).

Matches are nearest neighbours in feature space by L2 distance.  For L2-normalised
features (the learned FCGF descriptors) this is the same as the largest cosine
similarity; FPFH histograms are not normalised and are matched by plain L2 distance.

The similarity matrix of 5000 x 30000 points would need 600 MB at once, so it is built
in row chunks of bounded size and reduced to the best candidates chunk by chunk.  A chunk
of 2 MB stays in the caches between the matmul that writes it and the pass that reads
it: at one thread the register node's 1500 x 1500 matches take 5.7 ms instead of 8.6
with 8 MB chunks, the CLI's 5000 x 5000 52 instead of 61 (60 and 67 at two threads),
and each row's scores, hence the matches, do not depend on the chunk size.
"""

from __future__ import annotations

import numpy as np
import torch

from integer_ros.registration.match_kernel import best_columns

MATCH_MODES = ("one_way", "mutual", "topk")

# Upper bound on the elements of one (rows, M) similarity chunk: 512k floats = 2 MB.
_CHUNK_ELEMENTS = 1 << 19


def sample_indices(n: int, num: int, seed: int | torch.Generator = 0,
                   device: torch.device | str | None = None) -> torch.Tensor:
    """Seeded random subset of ``min(n, num)`` distinct indices of ``range(n)``, sorted.

    Args:
        n: population size.
        num: how many to keep; all of them (in order) when ``n <= num``.
        seed: an integer seed or a ``torch.Generator`` (CPU) to draw from.
        device: where the returned indices live.

    Returns:
        ``(min(n, num),) int64`` indices.
    """
    if n <= num:
        return torch.arange(n, device=device)
    gen = seed if isinstance(seed, torch.Generator) else torch.Generator().manual_seed(int(seed))
    # Drawn on the CPU so a seed gives the same subset on every device.
    idx = torch.randperm(n, generator=gen)[:num]
    return torch.sort(idx).values.to(device)


def _nearest(query: torch.Tensor, base: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """k nearest rows of ``base`` for every row of ``query`` by L2 distance, chunked.

    Args:
        query: ``(N, C)`` features.
        base: ``(M, C)`` features.
        k: neighbours per query row (``k <= M``).

    Returns:
        idx: ``(N, k) int64`` rows of ``base``, nearest first.
        dist: ``(N, k)`` L2 distances, in the dtype of ``query``.
    """
    # L2 ranking is shift invariant: centring on the base mean keeps the expansion below
    # precise for large non-negative histograms (FPFH) too.
    mean = base.mean(dim=0)
    base_c = base - mean  # (M, C)
    # argmin ||q - b||^2 = argmax (q.b - ||b||^2 / 2) = argmax [q, 1] . [b, -||b||^2 / 2]:
    # one matmul per chunk with the offset as a last column, no (N, M, C), no pass over
    # the scores to subtract it
    half_sq = 0.5 * (base_c * base_c).sum(dim=1, keepdim=True)  # (M, 1)
    base_aug = torch.cat([base_c, -half_sq], dim=1)  # (M, C + 1)
    query_aug = torch.cat([query - mean, torch.ones_like(query[:, :1])], dim=1)  # (N, C + 1)
    rows = max(1, _CHUNK_ELEMENTS // max(1, len(base)))
    idx_parts, dist_parts = [], []
    for start in range(0, len(query), rows):
        q = query[start:start + rows]  # (n, C)
        score = query_aug[start:start + rows] @ base_aug.T  # (n, M)
        # k = 1: max is 2.4x faster than topk here (5000 x 5000, 2 threads) and picks
        # the same row (the first of equal maxima); match_kernel finds that row faster
        idx = (best_columns(score) if k == 1
               else torch.topk(score, k, dim=1).indices)  # (n, k)
        # The exact distance of the few chosen pairs, not the expanded one.
        picked = base.index_select(0, idx.reshape(-1)).view(*idx.shape, -1)  # (n, k, C)
        dist = torch.linalg.vector_norm(q[:, None, :] - picked, dim=2)  # (n, k)
        idx_parts.append(idx)
        dist_parts.append(dist)
    return torch.cat(idx_parts), torch.cat(dist_parts)


def match_features(src_feats: torch.Tensor, tgt_feats: torch.Tensor, mode: str = "one_way",
                   topk: int = 2) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Feature-space correspondences from source to target points.

    Args:
        src_feats: ``(N, C)`` source features.
        tgt_feats: ``(M, C)`` target features, same device and dtype.
        mode: ``"one_way"``: the nearest target of every source point (K = N);
            ``"mutual"``: only pairs that are each other's nearest neighbour (K <= N);
            ``"topk"``: the ``topk`` nearest targets of every source point (K = N * topk,
            source-major, nearest first).
        topk: candidates per source point in ``"topk"`` mode.

    Returns:
        src_idx: ``(K,) int64`` rows of ``src_feats``.
        tgt_idx: ``(K,) int64`` rows of ``tgt_feats``.
        score: ``(K,)`` feature-space L2 distance of each pair (smaller is better).

    Raises:
        ValueError: for an unknown mode, a bad ``topk`` or mismatched feature widths.
    """
    if mode not in MATCH_MODES:
        raise ValueError(f"unknown matching mode '{mode}'; use one of {', '.join(MATCH_MODES)}")
    if src_feats.ndim != 2 or tgt_feats.ndim != 2 or src_feats.shape[1] != tgt_feats.shape[1]:
        raise ValueError(f"features must be (N, C) and (M, C), got {tuple(src_feats.shape)} "
                         f"and {tuple(tgt_feats.shape)}")
    if topk < 1:
        raise ValueError(f"topk must be >= 1, got {topk}")
    device = src_feats.device
    n, m = len(src_feats), len(tgt_feats)
    if n == 0 or m == 0:
        empty = torch.zeros(0, dtype=torch.int64, device=device)
        return empty, empty.clone(), torch.zeros(0, dtype=src_feats.dtype, device=device)
    if mode == "topk":
        k = min(topk, m)
        idx, dist = _nearest(src_feats, tgt_feats, k)  # (N, k)
        src_idx = torch.arange(n, device=device).repeat_interleave(k)
        return src_idx, idx.reshape(-1), dist.reshape(-1)
    nn_idx, nn_dist = _nearest(src_feats, tgt_feats, 1)  # (N, 1)
    nn_idx, nn_dist = nn_idx[:, 0], nn_dist[:, 0]
    src_idx = torch.arange(n, device=device)
    if mode == "mutual":
        back_idx, _ = _nearest(tgt_feats, src_feats, 1)  # (M, 1)
        keep = back_idx[nn_idx, 0] == src_idx  # (N,)
        src_idx, nn_idx, nn_dist = src_idx[keep], nn_idx[keep], nn_dist[keep]
    return src_idx, nn_idx, nn_dist


def match_features_np(src_feats: np.ndarray, tgt_feats: np.ndarray, mode: str = "one_way",
                      topk: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`match_features` for numpy features such as FPFH (33-D, not normalised).

    Computed in float32 with torch on the CPU; the plain L2 distance is used, so no
    normalisation is assumed.

    Returns:
        src_idx ``(K,) int64``, tgt_idx ``(K,) int64``, score ``(K,) float32`` (L2 distance).
    """
    src = torch.from_numpy(np.ascontiguousarray(src_feats, dtype=np.float32))
    tgt = torch.from_numpy(np.ascontiguousarray(tgt_feats, dtype=np.float32))
    src_idx, tgt_idx, score = match_features(src, tgt, mode=mode, topk=topk)
    return src_idx.numpy(), tgt_idx.numpy(), score.numpy()
