"""Scoring a bag without poses: pairs binned by time gap (or by reference distance), each
with a reference pose from FPFH + SC2-PCR + ICP computed once, against which any
checkpoint is scored (the held-out counterpart of the probe set).

A direct reference registers the pair itself, so it is only as good as FPFH on pairs far
apart, and FPFH cannot be scored against it.  :func:`chain_reference` makes references
that do not depend on any method's far pairs: the consecutive scans between the two
(each link FPFH + SC2-PCR + ICP, a near pair every method registers) composed into a
first pose, which ICP on the pair itself then refines.

Bins: KITTI's 5-50 m distance bins fit a car; a hand-held or indoor sensor moves a few
metres in seconds, so the default bins are 2 s wide up to 10 s (or 2 m wide up to 10 m).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from integer_ros.geometry import transform_errors
from integer_ros.train.adapt.buffer import NS

TIME_EDGES_S = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0)
DISTANCE_EDGES_M = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0)
RR_TRANS_M, RR_ROT_DEG = 2.0, 5.0  # the paper's success thresholds


@dataclass
class PosefreeReference:
    """Pairs (source i, target j) of a bag's scans with FPFH reference poses."""

    clouds: dict[int, np.ndarray]  # only the scans some pair uses
    stamps_ns: np.ndarray  # (N,) of every scan of the bag
    pairs: list[tuple[int, int]] = field(default_factory=list)
    T_ref: list[np.ndarray] = field(default_factory=list)
    bins: list[int] = field(default_factory=list)  # bin index of each pair
    edges: tuple[float, ...] = TIME_EDGES_S
    bin_by: str = "time"  # "time" (s) | "distance" (m of the reference translation)
    dropped: int = 0  # candidate pairs whose FPFH reference did not converge

    def labels(self) -> list[str]:
        unit = "s" if self.bin_by == "time" else "m"
        return [f"[{a:g},{b:g}) {unit}" for a, b in zip(self.edges[:-1], self.edges[1:])]


def _candidates(stamps_ns: np.ndarray, edges, per_bin: int) -> list[tuple[int, int]]:
    """Per time bin, ``per_bin`` pairs whose gap is the bin's middle, sources spread over
    the bag; with distance bins the candidates span every gap up to the last edge."""
    t = (stamps_ns - stamps_ns[0]) / NS
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        gap = 0.5 * (lo + hi) if lo > 0 else max(hi / 4, float(np.median(np.diff(t))))
        starts = np.flatnonzero(t + gap <= t[-1])
        for i in starts[np.linspace(0, len(starts) - 1, per_bin).round().astype(int)] if len(
                starts) else []:
            j = int(np.argmin(np.abs(t - (t[i] + gap))))
            if j > i and (int(i), j) not in out:
                out.append((int(i), j))
    return out


def build_reference(clouds_of, stamps_ns: np.ndarray, registrator, per_bin: int = 6,
                    edges=TIME_EDGES_S, bin_by: str = "time",
                    described: dict | None = None) -> PosefreeReference:
    """FPFH references for pairs of every bin.

    Args:
        clouds_of: ``index -> (N, 3)`` points of scan ``index``.
        stamps_ns: stamps of the bag's scans.
        registrator: an FPFH :class:`~integer_ros.registration.registrator.Registrator`
            (with ICP refinement, as the probe's).
        per_bin: pairs tried per bin.
        described: the registrator's descriptions by scan index, filled as they are made
            (:func:`chain_reference` of the same pairs reuses them).
    """
    ref = PosefreeReference({}, np.asarray(stamps_ns), edges=tuple(edges), bin_by=bin_by)
    desc = {} if described is None else described

    def describe(k):
        if k not in ref.clouds:
            ref.clouds[k] = clouds_of(k)
        if k not in desc:
            desc[k] = registrator.describe(ref.clouds[k])
        return desc[k]

    # distance bins are known only after registering: candidates come from the time bins
    cands = _candidates(ref.stamps_ns, TIME_EDGES_S if bin_by == "distance" else edges, per_bin)
    for i, j in cands:
        res = registrator.register_features(describe(i), describe(j))
        if not res.converged:
            ref.dropped += 1
            continue
        T = np.asarray(res.T_target_source)
        value = (ref.stamps_ns[j] - ref.stamps_ns[i]) / NS if bin_by == "time" else float(
            np.linalg.norm(T[:3, 3]))
        b = int(np.searchsorted(edges, value, side="right")) - 1
        if 0 <= b < len(edges) - 1:
            ref.pairs.append((i, j))
            ref.T_ref.append(T)
            ref.bins.append(b)
    return ref


@dataclass
class ChainedReference:
    """References composed from consecutive links (:func:`chain_reference`)."""

    reference: PosefreeReference  # the pairs whose chain closed, with the refined poses
    composed: list[np.ndarray] = field(default_factory=list)  # each pair's pose before ICP
    direct_agrees: list[bool] = field(default_factory=list)  # the direct reference agreed
    broken: int = 0  # pairs dropped: a link of their chain did not converge

    def summary(self) -> str:
        """One line: pairs, broken chains, how far ICP moved the composed poses and how
        many direct references agree."""
        moved = [transform_errors(T0, T) for T0, T in zip(self.composed, self.reference.T_ref)]
        return (f"references through the consecutive scans: {len(self.reference.pairs)} pairs "
                f"({self.broken} with a broken link); ICP moved the composed poses by at most "
                f"{max((m[1] for m in moved), default=0.0):.2f} m and "
                f"{max((m[0] for m in moved), default=0.0):.2f} deg; the direct reference "
                f"agrees on {sum(self.direct_agrees)} ({RR_TRANS_M:g} m / {RR_ROT_DEG:g} deg)")


def compose_links(links: dict[int, np.ndarray], i: int, j: int) -> np.ndarray:
    """``T_j_i`` from ``links[k] = T_(k+1)_k`` (scan k registered to scan k + 1), i < j."""
    T = np.eye(4)
    for k in range(i, j):
        T = links[k] @ T
    return T


def chain_reference(direct: PosefreeReference, clouds_of, registrator, refine,
                    described: dict | None = None) -> ChainedReference:
    """References for ``direct``'s pairs through the consecutive scans between them.

    Args:
        direct: the pairs (and their direct references, compared with the chained ones).
        clouds_of: ``index -> (N, 3)`` points of scan ``index`` (every scan between the
            pairs' ends is registered to the next).
        registrator: the FPFH + SC2-PCR + ICP registrator of the direct references.
        refine: ``(source_points, target_points, T_init) -> T``: ICP of a pair (the
            registrator's prepared points) from the composed pose.
        described: descriptions by scan index already made (:func:`build_reference`'s),
            filled with the ones made here.
    """
    ref = PosefreeReference({}, direct.stamps_ns, edges=direct.edges, bin_by=direct.bin_by,
                            dropped=direct.dropped)
    out = ChainedReference(ref)
    desc = {} if described is None else described
    links: dict[int, np.ndarray | None] = {}

    def describe(k):
        if k not in desc:
            desc[k] = registrator.describe(clouds_of(k))
        return desc[k]

    def link(k):
        if k not in links:
            res = registrator.register_features(describe(k), describe(k + 1))
            links[k] = np.asarray(res.T_target_source) if res.converged else None
        return links[k]

    for (i, j), T_direct, b in zip(direct.pairs, direct.T_ref, direct.bins):
        lo, hi = min(i, j), max(i, j)
        if any(link(k) is None for k in range(lo, hi)):
            out.broken += 1
            continue
        T = compose_links(links, lo, hi)
        T = T if i < j else np.linalg.inv(T)
        T_ref = np.asarray(refine(describe(i).points, describe(j).points, T))
        if direct.bin_by == "distance":  # binned by this reference's distance
            b = int(np.searchsorted(ref.edges, float(np.linalg.norm(T_ref[:3, 3])),
                                    side="right")) - 1
            if not 0 <= b < len(ref.edges) - 1:
                continue
        ref.clouds.setdefault(i, direct.clouds[i])
        ref.clouds.setdefault(j, direct.clouds[j])
        ref.pairs.append((i, j))
        ref.T_ref.append(T_ref)
        ref.bins.append(b)
        out.composed.append(T)
        rre, rte = transform_errors(np.asarray(T_direct), T_ref)
        out.direct_agrees.append(bool(rre < RR_ROT_DEG and rte < RR_TRANS_M))
    return out


def score_reference(registrator, ref: PosefreeReference, agree_trans_m: float = 0.6,
                    agree_rot_deg: float = 3.0) -> dict:
    """A checkpoint's registrations of the reference pairs, per bin: RR against the
    reference (2 m / 5 deg), the tighter agreement share, median errors and inliers."""
    feats = {k: registrator.describe(c) for k, c in ref.clouds.items()}
    rows = []
    for (i, j), T, b in zip(ref.pairs, ref.T_ref, ref.bins):
        res = registrator.register_features(feats[i], feats[j])
        rre, rte = transform_errors(np.asarray(res.T_target_source), T)
        rows.append((b, rre, rte, int(res.num_inliers)))
    bins = {}
    for b, label in enumerate(ref.labels()):
        sel = [r for r in rows if r[0] == b]
        if not sel:
            continue
        rre = np.array([r[1] for r in sel])
        rte = np.array([r[2] for r in sel])
        bins[label] = {
            "pairs": len(sel),
            "rr": 100.0 * float(np.mean((rre < RR_ROT_DEG) & (rte < RR_TRANS_M))),
            "agree": 100.0 * float(np.mean((rre < agree_rot_deg) & (rte < agree_trans_m))),
            "median_rte_m": float(np.median(rte)), "median_rre_deg": float(np.median(rre)),
            "median_inliers": float(np.median([r[3] for r in sel]))}
    vals = [v["rr"] for v in bins.values()]
    return {"bins": bins, "mrr": float(np.mean(vals)) if vals else float("nan"),
            "magree": float(np.mean([v["agree"] for v in bins.values()])) if vals else
            float("nan"), "pairs": len(rows)}


def format_posefree(rows: list[tuple[str, dict]],
                    against: str = "FPFH + SC2-PCR + ICP references") -> str:
    """One line per (name, score_reference dict): RR per bin, then the means; ``against``
    names the references in the legend."""
    labels = list(dict.fromkeys(k for _, s in rows for k in s["bins"]))
    width = max(10, *(len(n) for n, _ in rows))
    head = f"{'weights':<{width}} | " + " | ".join(f"{lab:>11}" for lab in labels) + \
        " | mRR  | mAgree"
    lines = [head, "-" * len(head)]
    for name, s in rows:
        cells = [f"{s['bins'][lab]['rr']:>11.1f}" if lab in s["bins"] else f"{'':>11}"
                 for lab in labels]
        lines.append(f"{name:<{width}} | " + " | ".join(cells) +
                     f" | {s['mrr']:>4.1f} | {s['magree']:>5.1f}")
    lines.append(f"RR per bin (%): within 2 m / 5 deg of the {against}; "
                 "mAgree: within the probe's tighter thresholds")
    return "\n".join(lines)
