"""The rows' best matches compiled (numba): the first column that holds each row's maximum.

Matching ranks a chunk of feature scores per source row and keeps the best column
(:func:`~integer_ros.registration.matching.match_features`, one-way and mutual modes).
``torch.max(dim=1)`` returns the maximum and its index in one serial pass; ``amax`` finds
the maxima in a vectorised pass, and this kernel then walks each row to the first column
equal to its maximum: the index ``torch.max`` returns (the first of equal maxima), at
about half its time for the register node's chunks (349 x 1500 scores, 1 thread: 0.35
ms against 0.66). A row whose maximum is NaN gets the first NaN, as ``torch.max`` does.

``$INTEGER_ROS_MATCH_ARGMAX=torch`` keeps ``torch.max`` (the bench's baseline sets it);
tensors off the CPU, other dtypes and a missing numba take it too.
"""

from __future__ import annotations

import os

import numpy as np
import torch

try:  # a missing numba leaves torch.max, which gives the same indices
    import numba

    AVAILABLE = True
except ImportError:  # pragma: no cover - numba is a pinned dependency
    AVAILABLE = False

ENV = "INTEGER_ROS_MATCH_ARGMAX"

if AVAILABLE:
    @numba.njit(cache=True, nogil=True)
    def _first_max(scores: np.ndarray, maxima: np.ndarray, out: np.ndarray) -> None:
        n, m = scores.shape
        for r in range(n):
            best = maxima[r]
            j = 0
            while j < m and scores[r, j] != best:
                j += 1
            if j == m:  # the maximum is NaN: its first NaN
                j = 0
                while j < m and scores[r, j] == scores[r, j]:
                    j += 1
                if j == m:
                    j = 0
            out[r] = j


def compiled(scores: torch.Tensor) -> bool:
    """Whether :func:`best_columns` runs the compiled walk for ``scores``: a contiguous
    float32 CPU matrix outside autograd, numba importable and ``$INTEGER_ROS_MATCH_ARGMAX``
    not ``torch``."""
    wanted = os.environ.get(ENV, "compiled").strip().lower() or "compiled"
    if wanted not in ("compiled", "torch"):
        raise ValueError(f"${ENV}={wanted!r}: use compiled or torch")
    return (AVAILABLE and wanted == "compiled" and scores.device.type == "cpu"
            and scores.dtype == torch.float32 and scores.ndim == 2 and scores.is_contiguous()
            and scores.shape[1] > 0 and not scores.requires_grad)


def best_columns(scores: torch.Tensor) -> torch.Tensor:
    """``scores.max(dim=1).indices`` as ``(n, 1) int64``: the first column of each row's
    maximum."""
    if not compiled(scores):
        return scores.max(dim=1, keepdim=True).indices
    out = np.empty(len(scores), np.int64)
    _first_max(scores.numpy(), scores.amax(dim=1).numpy(), out)
    return torch.from_numpy(out)[:, None]


def warm_up() -> None:
    """Compile (or load from the disk cache) the kernel on a tiny input."""
    if AVAILABLE:
        best_columns(torch.zeros(2, 3))
