"""Yaw priors: retry a weak registration with the source scan turned about z.

The student's features are learned on consecutive scans, which rarely turn by more than a
few degrees; they are not rotation invariant.  Pairs taken far apart along a trajectory
(the paper's protocol, a loop closure, a relocalisation) can turn by 40-90 deg, and the
student then fails where rotation-invariant FPFH succeeds.  Turning the source by a prior
yaw ``theta`` leaves a residual turn the student handles; the pose follows as

    T_target_source = T_target_turned @ T_turned_source,   T_turned_source = Rz(theta).

Each prior costs one more description of the source (the backbone) and one matching +
SC2-PCR.  Results are compared by their above-ground overlap (overlap.py), not by
inliers: a wrong turn still finds 30-80 SC2-PCR inliers on road structure (a straight road
looks alike turned by 180 deg), and on validation sequence 07 choosing by inliers let
wrong turns replace right answers where overlap never did.
Pure numpy; the caller supplies the attempt and the score.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from integer_ros.geometry import make_transform, yaw_rotation

# `evaluate --compare learned+yaw` when registration.yaw_priors_deg is empty: 60 deg
# apart, so the residual turn stays within the +-30 deg the student registers reliably.
DEFAULT_PRIORS_DEG = (60.0, 120.0, 180.0, 240.0, 300.0)
# ... and with registration.pose_alternatives 0: chosen on validation sim06 + sim07 (354
# pairs): mRR 74.0 -> 80.9, 23 pairs gained, none lost.
DEFAULT_ALTERNATIVES = 3


def pick_alternative(result, score: Callable[[np.ndarray], float], margin: float,
                     T_turned_source: np.ndarray | None = None):
    """Let an SC2-PCR runner-up pose replace ``result``'s pose when it overlaps more.

    ``result.alternatives`` are poses of the (turned) source like its own; a runner-up
    replaces the pose only with ``margin`` more overlap than ``result.overlap`` (set).
    A translation slide along a street keeps many inliers (the road, repeated facades)
    but overlaps little above the ground.

    Args:
        result: a RegistrationResult with ``overlap`` set and ``alternatives``.
        score: overlap of a pose ``T_target_source`` of the unturned source.
        margin: overlap a runner-up needs over the result's.
        T_turned_source: the source turn the poses map (None: no turn).

    Returns:
        ``result``, its pose, ``overlap`` and ``alternative`` (rank, 1..) updated when a
        runner-up won; its ``alternatives`` are emptied.
    """
    base = result.overlap
    for rank, T in enumerate(result.alternatives, start=1):
        T = np.asarray(T, np.float64)
        if T_turned_source is not None:
            T = T @ T_turned_source
        s = score(T)
        if s > base + margin and s > result.overlap:
            result.T_target_source, result.overlap, result.alternative = T, s, rank
    result.alternatives = []
    return result


def search_yaw_priors(first, priors_deg: Sequence[float],
                      attempt: Callable[[float, np.ndarray], object],
                      score: Callable[[np.ndarray], float], margin: float = 0.05):
    """Try each prior after ``first`` (the unturned result); return the best result.

    Args:
        first: the RegistrationResult of the unturned source; its ``overlap`` is set.
        priors_deg: yaw priors in degrees (0 and repeats are skipped).
        attempt: ``attempt(yaw_deg, T_turned_source)`` registers the source turned by
            that ``(4, 4)`` transform and returns its RegistrationResult, whose pose maps
            the turned source.
        score: overlap of a pose ``T_target_source`` of the unturned source.
        margin: a turned result replaces ``first`` only with an overlap larger by this.

    Returns:
        the turned result of highest overlap if it beats ``first`` by ``margin``, else
        ``first``. A turned result's pose is composed back onto the unturned source and
        its ``yaw_prior_deg`` and ``overlap`` set; the search time is in
        ``timings_ms["yaw_priors"]``.
    """
    t0 = time.perf_counter()
    best, tried = None, {0.0}
    for yaw in priors_deg:
        key = float(yaw) % 360.0
        if key in tried:
            continue
        tried.add(key)
        T_turned_source = make_transform(yaw_rotation(np.radians(key)), np.zeros(3))
        res = attempt(key, T_turned_source)
        res.T_target_source = np.asarray(res.T_target_source, np.float64) @ T_turned_source
        res.yaw_prior_deg = key
        res.overlap = score(res.T_target_source)
        pick_alternative(res, score, margin, T_turned_source)
        if best is None or res.overlap > best.overlap:
            best = res
    if best is None or best.overlap <= first.overlap + margin:
        best = first
    spent = (time.perf_counter() - t0) * 1e3
    best.timings_ms = dict(best.timings_ms)
    best.timings_ms["yaw_priors"] = spent
    best.timings_ms["total"] = first.timings_ms.get("total", 0.0) + spent
    return best
