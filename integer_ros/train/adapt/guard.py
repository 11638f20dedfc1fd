"""The guard's first line: an interval whose pseudo-label statistics collapsed (or whose
losses or weights went non-finite) is refused before its weights are even scored."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from integer_ros.train.adapt.config import GuardConfig


@dataclass
class Verdict:
    """The guard's decision on one interval."""

    accepted: bool
    reason: str  # why it was refused; "" when accepted
    steps: int
    teacher_inliers: float  # means over the interval
    labelled: float
    loss: float


def gap_bucket(stat) -> int:
    """The guard's frame-gap class of one step: 1 | 2-3 | 4-7 | 8-15 | 16-31 | ... (its
    pair gap, else the scheduled gap; 0 when neither is known)."""
    g = stat.pair_gap if np.isfinite(stat.pair_gap) and stat.pair_gap >= 1 else stat.gap
    return int(np.log2(g)) + 1 if g >= 1 else 0


def inliers_by_gap(stats: list) -> dict[int, float]:
    """Mean teacher inliers of the steps of each :func:`gap_bucket`."""
    groups: dict[int, list[float]] = {}
    for st in stats:
        groups.setdefault(gap_bucket(st), []).append(float(st.teacher_inliers))
    return {b: float(np.mean(v)) for b, v in groups.items()}


def judge(stats: list, weights_finite: bool, cfg: GuardConfig,
          reference: dict[int, float] | None) -> Verdict:
    """Accept an interval's update unless its pseudo-label statistics collapsed.

    Args:
        stats: the interval's :class:`~integer_ros.train.optim.StepStats` (non-empty).
        weights_finite: every student parameter is finite.
        cfg: the floors.
        reference: mean teacher inliers per frame-gap class (:func:`gap_bucket`) of the
            first accepted interval that trained on it (None or empty: none yet).  Far
            pairs have fewer inliers, so the collapse check compares like gaps only: the
            step-weighted mean of (interval / reference) over the classes both have.
            (Against the first interval's overall mean, a widening gap alone refused
            every update after step 100 of a 225-step HDL-32E run.)
    """
    losses = np.array([s.loss for s in stats], dtype=np.float64)
    inl = float(np.mean([s.teacher_inliers for s in stats]))
    lab = float(np.mean([s.labelled for s in stats]))
    loss = float(np.mean(losses))
    reasons = []
    if not np.isfinite(losses).all():
        reasons.append(f"{int((~np.isfinite(losses)).sum())} non-finite losses")
    if not weights_finite:
        reasons.append("non-finite weights")
    if not inl >= cfg.min_teacher_inliers:  # NaN fails too
        reasons.append(f"mean teacher inliers {inl:.1f} < guard.min_teacher_inliers "
                       f"{cfg.min_teacher_inliers:g}")
    if not lab >= cfg.min_labelled:
        reasons.append(f"labelled share {lab:.2f} < guard.min_labelled {cfg.min_labelled:g}")
    ref = reference or {}
    ratios = [float(st.teacher_inliers) / ref[b] for st in stats
              if ref.get(b := gap_bucket(st), 0) > 0]
    if ratios and not np.mean(ratios) >= cfg.min_inliers_vs_first:
        reasons.append(f"mean teacher inliers {np.mean(ratios):.2f} x the first accepted "
                       f"interval's at the same frame gaps < {cfg.min_inliers_vs_first:g}")
    return Verdict(not reasons, "; ".join(reasons), len(stats), inl, lab, loss)
