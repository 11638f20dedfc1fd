"""SC2-PCR: second-order spatial compatibility for robust pose estimation (torch).

Chen et al., CVPR 2022, as METHOD.md describes it for KITTI.  Given putative
correspondences ``src[i] <-> tgt[i]`` (mostly outliers), the estimator

1. builds the pairwise compatibility of correspondences (hard 0/1 and soft),
2. scores correspondences by the leading eigenvector of the soft matrix,
3. keeps spatially spread seeds by non-maximum suppression on the source points,
4. grows a consensus set per seed from second-order compatibility (two stages),
5. fits one weighted rigid transform per seed, all seeds at once,
6. keeps the hypothesis with most inliers and refines it on its inliers;
7. optionally also gives the runners-up that differ from it (distinct poses with the
   next inlier counts, refined when first read: a caller that checks poses by other
   means, overlap.py, reads them only for a doubtful result).

Everything runs on the device of the inputs.  The pieces are small pure functions so the
training code (Feature-Geometry Clustering) can reuse :func:`estimate_pose`: the
``(N, N)`` matrices and consensus sets are in :mod:`integer_ros.registration.sc2pcr.compatibility`, the rigid
fits in :mod:`integer_ros.registration.sc2pcr.pose_fit`, and every piece is importable from here too.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from integer_ros.compiled import threads
from integer_ros.config import SC2PCRConfig
from integer_ros.registration.matching import sample_indices
from integer_ros.registration.sc2pcr import bits, consensus_kernel, fit_kernel, upper
from integer_ros.registration.sc2pcr.compatibility import (
    _gather,
    compatibility,
    consensus_sets,
    consensus_subsets,
    consensus_weights,
    hard_compatibility_,
    leading_eigenvector,
    second_order_compatibility,
)
from integer_ros.registration.sc2pcr.pose_fit import (
    count_inliers,
    refine_pose,
    refine_poses,
    residuals,
    weighted_kabsch,
)

__all__ = ["RunnerUps", "SC2PCRResult", "compatibility", "consensus_sets", "consensus_subsets",
           "consensus_weights", "count_inliers", "distinct_runners_up", "estimate_pose",
           "hard_compatibility_", "leading_eigenvector", "refine_pose", "refine_poses",
           "residuals", "sc2pcr", "second_order_compatibility", "select_seeds",
           "weighted_kabsch"]

# Rows of the dense NMS fallback per block: bounded temporaries.
_BLOCK_ELEMENTS = 1 << 20
# Below this spread (m) a point set is collinear or a single point: no unique rotation.
_MIN_SPREAD = 1e-4
# Runner-up hypotheses count as distinct poses past the success thresholds of the
# evaluation protocol (METHOD.md: RTE 2 m, RRE 5 deg): closer ones are the same answer.
_DISTINCT_TRANSLATION = 2.0
_DISTINCT_ROTATION_DEG = 5.0


@dataclass
class SC2PCRResult:
    """Outcome of :func:`sc2pcr`.

    Attributes:
        T_target_source: ``(4, 4) float64``, maps source points into the target frame.
        inlier_mask: ``(K,) bool``, residual below ``cfg.inlier_threshold`` per input pair.
        num_inliers: ``inlier_mask.sum()``.
        inlier_ratio: ``num_inliers / K`` (0 for empty input).
        num_seeds: hypotheses that were evaluated.
        converged: False when the input was degenerate (identity returned).
        timings: wall time per stage in milliseconds.
        alternatives: ``(4, 4) float64`` refined runner-up poses, each distinct from the
            result and from each other, by decreasing inlier count (empty unless asked;
            a :class:`RunnerUps`, refined on first read).
    """

    T_target_source: np.ndarray
    inlier_mask: np.ndarray
    num_inliers: int
    inlier_ratio: float
    num_seeds: int
    converged: bool
    timings: dict[str, float] = field(default_factory=dict)
    alternatives: Sequence[np.ndarray] = field(default_factory=list)


class RunnerUps(Sequence):
    """SC2-PCR's runner-up poses, refined on first read (each costs a refinement on all
    correspondences; a caller that reads them only for a weak result pays for them
    there).  A sequence of ``(4, 4) float64`` arrays; equal to a list of the same."""

    def __init__(self, make: Callable[[], list[np.ndarray]]):
        self._make: Callable[[], list[np.ndarray]] | None = make
        self._poses: list[np.ndarray] = []

    def _read(self) -> list[np.ndarray]:
        if self._make is not None:
            with torch.no_grad():
                self._poses = self._make()
            self._make = None  # its tensors go with it
        return self._poses

    def __len__(self) -> int:
        return len(self._read())

    def __getitem__(self, i):
        return self._read()[i]

    def __eq__(self, other) -> bool:
        mine, theirs = self._read(), list(other)
        return len(mine) == len(theirs) and all(
            np.array_equal(a, b) for a, b in zip(mine, theirs))

    __hash__ = None  # mutable on first read

    def __repr__(self) -> str:
        return "RunnerUps(unread)" if self._make is not None else f"RunnerUps({self._poses!r})"


def _near_pairs(points: torch.Tensor, radius: float, max_candidates: int) -> torch.Tensor | None:
    """Ordered pairs ``(i, j)``, ``i != j``, of points closer than ``radius``, or None.

    A hash grid of cell size ``radius`` keeps this O(N log N) for spread-out points:
    neighbours lie in the 3 x 3 x 3 surrounding cells, and with z as the fastest key
    digit each 3-cell column is one contiguous range of sorted keys.  Returns None when
    the cells are so crowded that more than ``max_candidates`` pairs would be checked.

    Args:
        points: ``(N, 3)`` float points.
        radius: search radius (m), > 0.
        max_candidates: memory bound on the candidate pairs.

    Returns:
        ``(P, 2) int64`` index pairs, or None.
    """
    device = points.device
    cells = torch.floor(points / radius).to(torch.int64)  # (N, 3)
    cells -= cells.min(dim=0).values - 1  # >= 1, so the -1 offsets stay >= 0
    span = int(cells.max()) + 2
    key = (cells[:, 0] * span + cells[:, 1]) * span + cells[:, 2]  # (N,)
    sorted_key, order = torch.sort(key)
    steps = torch.tensor([-1, 0, 1], device=device)
    columns = ((steps[:, None] * span + steps[None, :]) * span).reshape(-1)  # (9,)
    centre = (key[:, None] + columns).reshape(-1)  # (N * 9,)
    lo = torch.searchsorted(sorted_key, centre - 1)
    count = torch.searchsorted(sorted_key, centre + 1, right=True) - lo  # (N * 9,)
    if int(count.sum()) > max_candidates:
        return None
    # One row per candidate pair: the query's owner and the position inside its range.
    owner = torch.arange(len(points), device=device).repeat_interleave(9)
    owner = owner.repeat_interleave(count)  # (Q,)
    start = torch.cumsum(count, 0) - count
    pos = torch.arange(len(owner), device=device) - start.repeat_interleave(count)
    other = order[lo.repeat_interleave(count) + pos]  # (Q,)
    dist = (points.index_select(0, owner) - points.index_select(0, other)).norm(dim=1)
    keep = (dist < radius) & (owner != other)
    return torch.stack([owner[keep], other[keep]], dim=1)


def _beaten(points: torch.Tensor, scores: torch.Tensor, radius: float) -> torch.Tensor:
    """``(N,) bool``: some point closer than ``radius`` has a strictly higher score."""
    n = len(points)
    beaten = torch.zeros(n, dtype=torch.bool, device=points.device)
    if n == 0:
        return beaten
    pairs = _near_pairs(points, radius, max_candidates=16 * _BLOCK_ELEMENTS)
    if pairs is not None:
        i, j = pairs[:, 0], pairs[:, 1]
        beaten[i[scores[j] > scores[i]]] = True
        return beaten
    # Crowded (a small scene at this radius): dense row blocks, bounded memory.
    rows = max(1, _BLOCK_ELEMENTS // max(1, n))
    for r0 in range(0, n, rows):
        near = torch.cdist(points[r0:r0 + rows], points) < radius  # (b, N)
        higher = scores[None, :] > scores[r0:r0 + rows, None]  # (b, N)
        beaten[r0:r0 + rows] = (near & higher).any(dim=1)
    return beaten


def select_seeds(points: torch.Tensor, scores: torch.Tensor, radius: float,
                 max_num: int, compiled: bool = False) -> torch.Tensor:
    """Non-maximum suppression: correspondences whose score is a local maximum.

    Args:
        points: ``(N, 3)`` source points of the correspondences (the NMS neighbourhood).
        scores: ``(N,)`` correspondence confidences.
        radius: NMS radius (m).
        max_num: at most this many seeds.
        compiled: suppress in fit_kernel's compiled pass (CPU tensors, numba), else
            by the torch grid; the same seeds.

    Returns:
        ``(S,) int64`` seed indices, ``S <= max_num``, by decreasing score.
    """
    beaten = (fit_kernel.beaten(points.float(), scores.float(), radius) if compiled
              else _beaten(points, scores, radius))
    cand = torch.nonzero(~beaten)[:, 0]  # (C,)
    order = torch.argsort(scores[cand], descending=True, stable=True)
    return cand[order[:max_num]]


# --------------------------------------------------------------------------- estimator

SC2_KERNELS = ("auto", "bits", "int8", "float32")
# Which SC2 product runs; ``auto`` unless set (the bench sets it to compare them).
SC2_KERNEL_ENV = "INTEGER_ROS_SC2_KERNEL"
# The seeds' suppression and the hypotheses: compiled where numba is, or torch.
SC2_FITS_ENV = "INTEGER_ROS_SC2_FITS"


def amx_available() -> bool:
    """Whether the int8 GEMM can take AMX tiles: the CPU has them and oneDNN is not
    capped below them (``$ONEDNN_MAX_CPU_ISA``)."""
    amx = getattr(torch.cpu, "_is_amx_tile_supported", None)
    cap = os.environ.get("ONEDNN_MAX_CPU_ISA", "").upper()
    return bool(amx is not None and amx()) and (not cap or "AMX" in cap or cap == "ALL")


def sc2_kernel(device: torch.device) -> str:
    """How the SC2 product is computed on ``device``.

    - ``int8``: CPUs with AMX multiply int8 many times faster than float32; the int8
      counts are rounded to bfloat16 (:func:`second_order_compatibility`), exact up to
      256 shared neighbours and within 0.4 % above, which only reorders near-ties in
      the top-k1 choice;
    - ``bits``: other CPUs: popcounts of packed bits (:mod:`.bits`), the exact counts
      of the float32 GEMM at a fraction of its cost;
    - ``float32``: GPUs (and CPUs without numba): the GEMM, exact counts.

    ``$INTEGER_ROS_SC2_KERNEL`` picks one on the CPU (``int8`` runs anywhere, fast only
    with AMX).
    """
    if device.type != "cpu":
        return "float32"
    wanted = os.environ.get(SC2_KERNEL_ENV, "auto").strip().lower() or "auto"
    if wanted not in SC2_KERNELS:
        raise ValueError(f"${SC2_KERNEL_ENV}={wanted!r}: use one of {', '.join(SC2_KERNELS)}")
    if wanted == "auto":
        wanted = "int8" if amx_available() else "bits"
    if wanted == "bits" and not bits.AVAILABLE:
        return "float32"
    return wanted


def compiled_fits(device: torch.device) -> bool:
    """Seeds and hypotheses in fit_kernel's compiled passes: on the CPU where numba is,
    unless ``$INTEGER_ROS_SC2_FITS`` is ``torch`` (the bench's baseline sets it)."""
    wanted = os.environ.get(SC2_FITS_ENV, "compiled").strip().lower() or "compiled"
    if wanted not in ("compiled", "torch"):
        raise ValueError(f"${SC2_FITS_ENV}={wanted!r}: use compiled or torch")
    return device.type == "cpu" and fit_kernel.AVAILABLE and wanted == "compiled"


def _hard_dtype(device: torch.device) -> torch.dtype:
    """Dtype of the 0/1 matrix in the SC2 GEMM (int8 or float32, :func:`sc2_kernel`)."""
    return torch.int8 if sc2_kernel(device) == "int8" else torch.float32


class _Workspace(threading.local):
    """Per-thread CPU buffers for the (N, N) matrices (or the soft one's packed upper
    triangle, upper.py), kept between calls.

    A fresh 256 MB matrix (N = 8000) costs about 60 ms of page faults on first touch,
    as much as computing it; a registration node calls with the same N every scan.
    CUDA's caching allocator already does this, so other devices allocate normally.
    """

    def __init__(self) -> None:
        self.buffers: dict[str, torch.Tensor] = {}
        self.packed: np.ndarray | None = None

    def col_bits(self, n: int) -> np.ndarray:
        """A zeroed ``(n, words(n)) uint64`` array for the packed hard columns."""
        size = n * bits.words(n)
        if self.packed is None or self.packed.size < size:
            self.packed = np.empty(size, np.uint64)
        out = self.packed[:size].reshape(n, bits.words(n))
        out.fill(0)
        return out

    def flat(self, name: str, size: int, dtype: torch.dtype,
             device: torch.device) -> torch.Tensor:
        """A ``(size,)`` buffer, kept per ``name`` on the CPU (grown when too small)."""
        if device.type != "cpu":
            return torch.empty(size, dtype=dtype, device=device)
        buf = self.buffers.get(name)
        if buf is None or buf.dtype != dtype or buf.numel() < size:
            buf = None
            self.buffers.pop(name, None)  # free the smaller one before allocating
            buf = self.buffers[name] = torch.empty(size, dtype=dtype)
        return buf[:size]

    def matrix(self, name: str, n: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
        return self.flat(name, n * n, dtype, device).view(n, n)


_workspace = _Workspace()


def _is_degenerate(points: torch.Tensor) -> bool:
    """Fewer than 3 points, or all on one line / at one spot: rotation is not unique."""
    if len(points) < 3:
        return True
    centred = points - points.mean(dim=0)
    spread = torch.linalg.svdvals(centred.to(torch.float64)) / (len(points) ** 0.5)
    return bool(spread[1] < _MIN_SPREAD)


class _Clock:
    """Per-stage wall times in ms; syncs CUDA so the numbers mean something there."""

    def __init__(self, device: torch.device):
        self.sync = device.type == "cuda"
        self.times: dict[str, float] = {}
        self.start = self.last = time.perf_counter()

    def lap(self, name: str) -> None:
        if self.sync:
            torch.cuda.synchronize()
        now = time.perf_counter()
        self.times[name] = (now - self.last) * 1e3
        self.last = now

    def total(self) -> dict[str, float]:
        self.times["total"] = (self.last - self.start) * 1e3
        return self.times


def _near(T: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """``(B,) bool``: pose ``b`` is within 2 m and 5 deg of ``T`` (the same answer).

    The batched torch form of :func:`integer_ros.geometry.transform_errors` against the
    protocol's thresholds: the rotation angle of ``R_b R^T`` from its trace
    (``trace(A B^T) = sum(A * B)``), the translations directly.
    """
    T = T.to(poses.dtype)
    cos = ((poses[:, :3, :3] * T[:3, :3]).sum(dim=(1, 2)) - 1.0) / 2.0  # (B,)
    shift = (poses[:, :3, 3] - T[:3, 3]).norm(dim=1)  # (B,)
    return (cos >= float(np.cos(np.radians(_DISTINCT_ROTATION_DEG)))) & (
        shift <= _DISTINCT_TRANSLATION)


def distinct_runners_up(hyps: torch.Tensor, counts: torch.Tensor, best: torch.Tensor,
                        num: int) -> list[int]:
    """Up to ``num`` hypotheses, by decreasing count, distinct from ``best`` and each other.

    Distinct: translation apart by more than 2 m or rotation by more than 5 deg.  Greedy
    in count order; each pick removes the hypotheses near it in one batched test, so the
    cost is ``num`` passes over the hypotheses, however many repeat the best pose.

    Args:
        hyps: ``(S, 4, 4)`` poses (one centring for all, so translations compare).
        counts: ``(S,)`` inlier counts.
        best: ``(4, 4)`` the chosen pose.
        num: at most this many.

    Returns:
        indices into ``hyps``.
    """
    if num <= 0:  # the default: no sort, no nearness test on every call
        return []
    order = torch.argsort(counts, descending=True, stable=True)
    order = order[counts[order] >= 3]
    cands = hyps[order]  # (C, 4, 4)
    alive = ~_near(best, cands)
    chosen: list[int] = []
    while len(chosen) < num:
        left = torch.nonzero(alive)
        if len(left) == 0:
            break
        j = int(left[0, 0])
        chosen.append(int(order[j]))
        alive &= ~_near(cands[j], cands)
    return chosen


def _hypothesis(src: torch.Tensor, tgt: torch.Tensor, cfg: SC2PCRConfig,
                clock: _Clock, alternatives: int = 0
                ) -> tuple[torch.Tensor, int, Callable[[], list[torch.Tensor]]]:
    """Best refined transform of centred float32 correspondences, the seed count and
    a function that gives up to ``alternatives`` refined distinct runners-up."""
    n = len(src)
    device, kernel = src.device, sc2_kernel(src.device)
    # int8: a separate 0/1 matrix is written with the soft one; bits: the packed columns
    # are, with the soft matrix's upper triangle (upper.py); float32: the soft matrix
    # itself is rounded up in place after the eigenvector
    hard = _workspace.matrix("hard", n, torch.int8, device) if kernel == "int8" else None
    col_bits = _workspace.col_bits(n) if kernel == "bits" else None
    if col_bits is not None:  # compiled: the upper triangle and all the packed columns
        tri = _workspace.flat("soft", upper.triangle_size(n), torch.float32, device)
        soft = upper.soft_upper(src, tgt, cfg.d_thr, tri, col_bits)  # (N (N + 1) / 2,)
        clock.lap("compatibility")
        scores = upper.leading_eigenvector_upper(soft, n, cfg.power_iters, cfg.power_tol)
    else:
        soft = compatibility(src, tgt, cfg.d_thr, hard=hard,
                             out=_workspace.matrix("soft", n, torch.float32, device))  # (N, N)
        clock.lap("compatibility")
        scores = leading_eigenvector(soft, cfg.power_iters, cfg.power_tol)  # (N,)
    clock.lap("eigenvector")
    if kernel == "float32":
        hard = hard_compatibility_(soft)  # (N, N); soft is spent
    clock.lap("hard")
    fits = compiled_fits(device)  # the seeds and the hypotheses both, once per estimate
    seeds = select_seeds(src, scores, cfg.nms_radius, max(1, int(n * cfg.seed_ratio)),
                         compiled=fits)  # (S,)
    clock.lap("seeds")
    sets = None  # the consensus sets' points, where the torch weights gathered them
    if col_bits is not None:  # compiled: stage-1 sets straight from the popcounts,
        with threads(torch.get_num_threads()):  # then stage 2 and weights per seed
            # the seeds' rows are their columns (C is symmetric)
            _, first = bits.second_order_top_bits(col_bits[seeds.numpy()], col_bits, n,
                                                  min(cfg.k1, n))  # (S, k1)
            del soft
            clock.lap("sc2")
            members, weights = consensus_kernel.consensus(
                src, tgt, seeds, first, cfg.k2, cfg.d_thr, cfg.power_iters,
                cfg.power_tol)  # (S, k2) x2
    else:
        sc2 = second_order_compatibility(hard, seeds)  # (S, N)
        del soft, hard
        clock.lap("sc2")
        members = consensus_sets(src, tgt, seeds, sc2, cfg.k1, cfg.k2, cfg.d_thr)  # (S, k2)
        del sc2
        src_sets, tgt_sets = _gather(src, members), _gather(tgt, members)  # (S, k2, 3)
        weights = consensus_weights(src_sets, tgt_sets, cfg.d_thr, cfg.power_iters,
                                    cfg.power_tol)  # (S, k2)
        sets = src_sets, tgt_sets
    clock.lap("consensus")
    if fits:  # fits and counts in one compiled pass
        with threads(torch.get_num_threads()):
            hyps, counts = fit_kernel.hypotheses(src, tgt, members, weights,
                                                 cfg.inlier_threshold)  # (S, 4, 4), (S,)
    else:
        if sets is None:
            sets = _gather(src, members), _gather(tgt, members)  # (S, k2, 3)
        hyps = weighted_kabsch(*sets, weights)  # (S, 4, 4)
        counts = count_inliers(hyps, src, tgt, cfg.inlier_threshold)  # (S,)
    best = hyps[torch.argmax(counts)]
    clock.lap("hypotheses")
    T = refine_pose(best, src, tgt, cfg.refine_threshold, cfg.refine_iters)
    clock.lap("refine")

    def runner_ups() -> list[torch.Tensor]:
        # refinement can pull two distinct hypotheses onto one pose: candidates are
        # refined in order, a batch of `alternatives` at a time, and kept while distinct
        # from the answer and the ones kept
        others: list[torch.Tensor] = []
        if alternatives <= 0:
            return others
        order = distinct_runners_up(hyps, counts, best, 3 * alternatives)
        for start in range(0, len(order), alternatives):
            batch = hyps[order[start:start + alternatives]]
            for refined in refine_poses(batch, src, tgt, cfg.refine_threshold,
                                        cfg.refine_iters):
                if not _near(refined, torch.stack([T, *others])).any():
                    others.append(refined)
                    if len(others) == alternatives:
                        return others
        return others

    return T, len(seeds), runner_ups


def _solve(src: torch.Tensor, tgt: torch.Tensor, cfg: SC2PCRConfig, seed: int,
           threshold: float, alternatives: int = 0
           ) -> tuple[torch.Tensor, torch.Tensor, int, bool, dict[str, float],
                      Callable[[], list[torch.Tensor]]]:
    """Shared body of :func:`estimate_pose` and :func:`sc2pcr` (see there).

    Returns:
        T ``(4, 4) float64``, inlier mask ``(K,)``, seed count, converged, timings,
        a function giving the runner-up poses (float64, uncentred).
    """
    if len(src) != len(tgt):
        raise ValueError(f"src and tgt differ in length: {len(src)} vs {len(tgt)}")
    device = src.device
    clock = _Clock(device)
    eye = torch.eye(4, dtype=torch.float64, device=device)
    src64, tgt64 = src.to(torch.float64), tgt.to(torch.float64)
    valid = torch.isfinite(src64).all(dim=1) & torch.isfinite(tgt64).all(dim=1)  # (K,)
    idx = torch.nonzero(valid)[:, 0]
    idx = idx[sample_indices(len(idx), cfg.max_correspondences, seed, device)]
    a64, b64 = src64[idx], tgt64[idx]  # (N, 3)
    if _is_degenerate(a64) or _is_degenerate(b64):
        mask = torch.zeros(len(src), dtype=torch.bool, device=device)
        return eye, mask, 0, False, clock.total(), list
    # Centred float32: full speed, and the inlier-count expansion stays precise.
    ca, cb = a64.mean(dim=0), b64.mean(dim=0)
    T_c, num_seeds, runner_ups = _hypothesis((a64 - ca).float(), (b64 - cb).float(), cfg, clock,
                                         alternatives)

    def uncentred(T_c: torch.Tensor) -> torch.Tensor:  # b = R (a - ca) + t_c + cb
        T = T_c.clone()
        T[:3, 3] = T_c[:3, 3] + cb - T_c[:3, :3] @ ca
        return T

    T = uncentred(T_c)
    r = torch.full((len(src),), float("inf"), dtype=torch.float64, device=device)
    r[valid] = residuals(T, src64[valid], tgt64[valid])
    mask = r < threshold
    clock.lap("inliers")
    return (T, mask, num_seeds, True, clock.total(),
            lambda: [uncentred(o) for o in runner_ups()])


def _as_tensor(x: np.ndarray | torch.Tensor) -> torch.Tensor:
    """``(K, 3)`` torch view of numpy or torch points; ValueError for other shapes."""
    t = torch.from_numpy(np.asarray(x)) if not isinstance(x, torch.Tensor) else x
    if t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"correspondence points must be (K, 3), got {tuple(t.shape)}")
    return t


def estimate_pose(src: torch.Tensor, tgt: torch.Tensor, cfg: SC2PCRConfig,
                  inlier_threshold: float | None = None,
                  seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose of a correspondence set and its inliers, staying in torch on the input device.

    Args:
        src: ``(K, 3)`` source points of the correspondences.
        tgt: ``(K, 3)`` matched target points (same device).
        cfg: estimator settings.
        inlier_threshold: radius (m) of the returned inlier mask; ``cfg.inlier_threshold``
            when None.
        seed: subsampling seed when ``K > cfg.max_correspondences``.

    Returns:
        T_target_source: ``(4, 4) float64`` tensor (identity for degenerate input).
        inlier_mask: ``(K,) bool`` tensor (all False for degenerate input).
    """
    thr = cfg.inlier_threshold if inlier_threshold is None else inlier_threshold
    with torch.no_grad():
        T, mask, _, _, _, _ = _solve(_as_tensor(src), _as_tensor(tgt), cfg, seed, thr)
    return T, mask


def sc2pcr(src: np.ndarray | torch.Tensor, tgt: np.ndarray | torch.Tensor,
           cfg: SC2PCRConfig | None = None, seed: int = 0,
           alternatives: int = 0) -> SC2PCRResult:
    """Robust rigid registration of putative correspondences ``src[i] <-> tgt[i]``.

    Args:
        src: ``(K, 3)`` source points (numpy or torch, float32 or float64).
        tgt: ``(K, 3)`` target points; torch inputs are processed on their device.
        cfg: estimator settings (defaults: KITTI).
        seed: subsampling seed when ``K > cfg.max_correspondences``.
        alternatives: also give up to this many refined runner-up poses that differ
            from the result by more than 2 m or 5 deg (by decreasing inlier count),
            refined when the result's ``alternatives`` are first read.

    Returns:
        An :class:`SC2PCRResult`; degenerate input (fewer than 3 valid pairs, points on
        a line or at one spot) gives the identity, zero inliers and ``converged=False``.
    """
    cfg = cfg or SC2PCRConfig()
    a, b = _as_tensor(src), _as_tensor(tgt)
    with torch.no_grad():
        T, mask, num_seeds, ok, timings, runner_ups = _solve(
            a, b, cfg, seed, cfg.inlier_threshold, alternatives)
    k, num = len(a), int(mask.sum())
    return SC2PCRResult(T_target_source=T.cpu().numpy(), inlier_mask=mask.cpu().numpy(),
                        num_inliers=num, inlier_ratio=num / k if k else 0.0,
                        num_seeds=num_seeds, converged=ok, timings=timings,
                        alternatives=RunnerUps(
                            lambda: [o.cpu().numpy() for o in runner_ups()])
                        if alternatives else [])
