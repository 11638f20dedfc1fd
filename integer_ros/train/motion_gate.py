"""Motion gate: refuse a far pair's pseudo-label pose that contradicts the teacher's motion.

A teacher that cannot register a far pair does not fail loudly: its SC2-PCR pose falls onto
a near-identity solution that sensor-fixed structure (ground rings, the ego vehicle's
shadow) agrees with, with as many inliers as a true pose.  Trained on, those labels teach
the student that identity is right and stage 2 collapses (without the gate: tIR 0.83 ->
0.02 while 85 % of the pairs stay labelled).

The gate asks the teacher for one more, easy estimate: the probe pair (source frame,
source frame + ``probe_gap``).  At constant speed the far pair's translation is the
probe's times ``gap / probe_gap``; a far pose whose translation length disagrees by more
than ``tol_abs + tol_rel * expected`` is refused (the pair gives no labels and no PBSA hard
samples).  A stopped vehicle expects ~0 m and keeps its near-identity poses.  Ground truth
is never read: both poses are the teacher's.

Pure torch/numpy; :class:`~integer_ros.train.step.TeacherStudentStep` calls it.
"""

from __future__ import annotations

from dataclasses import replace

import torch

from integer_ros.train.config import MotionGateConfig
from integer_ros.train.fgc import FGCResult


def expected_length(T_probe_source: torch.Tensor, gap: int, probe_gap: int) -> float:
    """Translation length of the far pair at the probe's speed (m)."""
    return float(T_probe_source[:3, 3].norm()) * gap / probe_gap


def consistent(T_target_source: torch.Tensor, T_probe_source: torch.Tensor, gap: int,
               probe_gap: int, cfg: MotionGateConfig) -> bool:
    """True when the far pose's translation length matches the extrapolated probe."""
    expected = expected_length(T_probe_source, gap, probe_gap)
    got = float(T_target_source[:3, 3].norm())
    return abs(got - expected) <= cfg.tol_abs + cfg.tol_rel * expected


def needs_probe(gap: int, cfg: MotionGateConfig) -> bool:
    """Whether a pair of this gap is gated (short pairs are trusted as they are)."""
    return cfg.enabled and gap > cfg.min_gap


def refuse(res: FGCResult) -> FGCResult:
    """The same pass with no trusted inliers: no labels, no anchors, no hard samples."""
    return replace(res, inliers=res.inliers[:0], hard=res.hard[:0])
