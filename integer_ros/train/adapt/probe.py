"""The guard that drift cannot fool: a fixed probe set of buffered scan pairs, each with
a reference pose from FPFH + SC2-PCR (+ ICP) computed once, on which every candidate
checkpoint is scored without ground truth.

Why fixed: the teacher's own statistics (inliers, labelled share) fall when the student
drifts, but they also fall when the schedule reaches far pairs; the same pairs scored by
the same rule give numbers that can be compared across a whole run. Why FPFH: its pose
does not depend on the network being judged, so a drifting network cannot move its own
yardstick.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from integer_ros.config import RegistrationConfig, RegistratorConfig
from integer_ros.geometry import transform_errors
from integer_ros.train.adapt.buffer import NS, BufferedScan

PROBE_FILE = "probe.npz"


@dataclass
class ProbePair:
    """A probe pair: scans, their stamps and the FPFH reference ``T_target_source``."""

    source: np.ndarray  # (N, 3) float32
    target: np.ndarray
    source_ns: int
    target_ns: int
    T_ref: np.ndarray  # (4, 4)
    ref_inliers: int

    @property
    def gap_s(self) -> float:
        return (self.target_ns - self.source_ns) / NS


@dataclass
class ProbeScore:
    """One checkpoint on the probe set."""

    score: float  # agree + inlier_weight * inlier_ratio
    agree: float  # share of pairs within agree_trans_m / agree_rot_deg of the reference
    inlier_ratio: float  # mean share of its feature matches that the reference pose explains
    pairs: int
    agreeing: list[bool] = field(default_factory=list)  # per pair, as ProbeSet.pairs
    median_rte_m: float = float("nan")
    median_rre_deg: float = float("nan")

    def as_dict(self) -> dict:
        return asdict(self)


def registrator_config(cfg, icp: bool) -> RegistratorConfig:
    """The adapt config's preprocessing, matching and SC2-PCR for a probe registrator
    (method fpfh: nothing is loaded at construction; the candidate's is set after)."""
    p = cfg.probe
    # the candidate's own poses are judged: no runner-up poses
    reg = RegistrationConfig(method="fpfh", min_inliers=p.min_reference_inliers,
                             icp_refine=icp, icp_threshold=2.0 * cfg.data.voxel_size,
                             pose_alternatives=0)
    matching = dataclasses.replace(cfg.matching, num_samples=p.num_samples)
    return RegistratorConfig(data=cfg.data, model=copy.deepcopy(cfg.model),
                             matching=matching, sc2pcr=cfg.sc2pcr, fpfh=p.fpfh,
                             registration=reg)


def _fpfh_registrator(cfg):
    from integer_ros.registration.registrator import Registrator

    rcfg = registrator_config(cfg, cfg.probe.reference_icp)
    rcfg.model.num_threads = 0  # leave the process' torch threads as the node set them
    return Registrator(rcfg, device="cpu")


def _learned_registrator(cfg, model, device):
    """A registrator that describes scans with ``model`` (a copy in eval mode)."""
    from integer_ros.registration.registrator import Registrator

    rcfg = registrator_config(cfg, False)  # the paper's protocol: no ICP on the candidate
    rcfg.model.num_threads = 0
    reg = Registrator(rcfg, device=device)
    reg.model, reg.method, reg.model_id = copy.deepcopy(model).eval(), "learned", "candidate"
    return reg


def probe_gaps(n: int, gap_min_s: float, gap_max_s: float) -> np.ndarray:
    """``n`` gaps spread evenly over ``[gap_min_s, gap_max_s]`` (s)."""
    return np.linspace(gap_min_s, gap_max_s, n) if n > 1 else np.array([gap_min_s])


def select_probe(segment: list[BufferedScan], points_of, cfg) -> list[ProbePair]:
    """The probe pairs of one segment: gaps spread over the schedule's range, sources
    spread over the segment's time, each with a converged FPFH reference.

    Args:
        segment: consecutive buffered scans (one segment), oldest first.
        points_of: ``scan -> (N, 3)`` points as training sees them.
        cfg: the adapt node's config.
    """
    if len(segment) < 2:
        return []
    stamps = np.array([s.stamp_ns for s in segment], dtype=np.int64)
    span = (stamps[-1] - stamps[0]) / NS
    s = cfg.schedule
    gaps = probe_gaps(cfg.probe.pairs, s.gap_min_s, min(s.gap_max_s, span))
    fpfh, used, out, described = _fpfh_registrator(cfg), set(), [], {}

    def describe(k: int):  # each scan once: FPFH of a 75k-point scan takes ~1 s
        if k not in described:
            described[k] = fpfh.describe(points_of(segment[k]))
        return described[k]

    for k, gap in enumerate(gaps):
        # sources spread over the segment; a pair without a trusted reference tries
        # the next offsets before its gap is given up
        for frac in ((k + 0.5) / len(gaps), (k + 0.25) / len(gaps)):
            t0 = stamps[0] + int(frac * (span - gap) * NS)
            i = int(np.argmin(np.abs(stamps - t0)))
            j = int(np.argmin(np.abs(stamps - (stamps[i] + int(gap * NS)))))
            if j <= i or (i, j) in used:
                continue
            res = fpfh.register_features(describe(i), describe(j))
            if res.converged:
                used.add((i, j))
                src, tgt = points_of(segment[i]), points_of(segment[j])
                out.append(ProbePair(src.copy(), tgt.copy(), int(stamps[i]), int(stamps[j]),
                                     np.asarray(res.T_target_source), int(res.num_inliers)))
                break
    return out


def match_inlier_ratio(reg, source, target, T_ref: np.ndarray, threshold: float) -> float:
    """Share of the candidate's feature matches (the registrator's sampling and matching)
    within ``threshold`` of each other under the reference pose: feature quality at a
    fixed threshold, whatever pose the estimator then picks."""
    from integer_ros.geometry import transform_points

    if len(source.sample) == 0 or len(target.sample) == 0:
        return 0.0
    src, tgt = (x.cpu().numpy() for x in reg.correspondences(source, target))
    d = np.linalg.norm(transform_points(T_ref, src) - tgt, axis=1)
    return float(np.mean(d < threshold))


def score_model(pairs: list[ProbePair], model, cfg, device) -> ProbeScore:
    """``model`` on the probe pairs: agreement of its pose with each reference, and the
    inlier ratio of its matches under the reference (sc2pcr.inlier_threshold)."""
    p = cfg.probe
    if not pairs:
        return ProbeScore(float("nan"), float("nan"), float("nan"), 0)
    reg = _learned_registrator(cfg, model, device)
    agree, ratios, rre, rte = [], [], [], []
    for pair in pairs:
        src, tgt = reg.describe(pair.source), reg.describe(pair.target)
        res = reg.register_features(src, tgt)
        r, t = transform_errors(np.asarray(res.T_target_source), pair.T_ref)
        agree.append(bool(r < p.agree_rot_deg and t < p.agree_trans_m))
        ratios.append(match_inlier_ratio(reg, src, tgt, pair.T_ref, cfg.sc2pcr.inlier_threshold))
        rre.append(r)
        rte.append(t)
    a, ir = float(np.mean(agree)), float(np.mean(ratios))
    return ProbeScore(a + p.inlier_weight * ir, a, ir, len(pairs), agree,
                      float(np.median(rte)), float(np.median(rre)))


def save_probe(path: Path, pairs: list[ProbePair]) -> Path:
    """The probe set, so that a restart scores on the same pairs (atomic write)."""
    arrays = {"stamps": np.array([[q.source_ns, q.target_ns] for q in pairs], np.int64),
              "T_ref": np.array([q.T_ref for q in pairs], np.float64).reshape(-1, 4, 4),
              "ref_inliers": np.array([q.ref_inliers for q in pairs], np.int64)}
    for k, q in enumerate(pairs):
        arrays[f"source_{k}"], arrays[f"target_{k}"] = q.source, q.target
    tmp = path.with_name(f".{path.name}.tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)
    return path


def load_probe(path: Path) -> list[ProbePair]:
    with np.load(path) as z:
        return [ProbePair(z[f"source_{k}"], z[f"target_{k}"], int(st[0]), int(st[1]),
                          z["T_ref"][k], int(z["ref_inliers"][k]))
                for k, st in enumerate(z["stamps"])]
