"""The Registrator facade: register(source, target) -> RegistrationResult.

Steps for one pair (each a small core module):
  1. preprocess: finite, range crop, point cap          (preprocess.py)
  2. describe each scan once: a seeded sample of ``matching.num_samples`` keypoints and
     their learned student features (model/backbone.py; the network's last level runs
     only where the sample reads it) or FPFH (fpfh.py); a raw pair's two scans at once
     on two threads at one torch thread each (``model.parallel_pair``)
  3. match sampled features one-way / mutual / top-k    (matching.py)
  4. SC2-PCR on the correspondences                      (sc2pcr/), or Open3D RANSAC
  5. optional checks by above-ground overlap (overlap.py): when the learned result
     overlaps little, SC2-PCR's distinct runner-up poses are scored too
     (``pose_alternatives``) and the source is turned by each configured yaw, described
     again and registered; the largest overlap wins (yaw_priors.py)
  6. method ``auto`` (auto.py): a weak learned result (pose-free score: inliers,
     constraint ratio, above-ground overlap) also runs FPFH + SC2-PCR; the pose whose
     scan points overlap more is kept and ``path`` says which one won
  7. optional point-to-plane ICP (off: the paper's protocol has none)
  8. converged = enough inliers on a scene that constrains every direction
     (degeneracy.py, measured on a scan's first registration, not while describing it);
     a failure is a result, never an exception.

Scan descriptions (:class:`ScanFeatures`) are reusable: the node describes each scan once
and uses it as the source of one pair and the target of the next.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from integer_ros.config import LEARNED_METHODS, RegistratorConfig, resolve_device
from integer_ros.registration.preprocess import prepare_points


@dataclass
class ScanFeatures:
    """One scan, described once: keypoints, their features and a sampled subset."""

    points: np.ndarray  # (N, 3) float32, preprocessed
    keypoints: np.ndarray  # (M, 3) float32, one per voxel
    feats: object  # (S, D) of keypoints[sample]: torch.Tensor (learned) or np.ndarray (FPFH)
    sample: np.ndarray  # (S,) indices into keypoints used for matching
    kind: str  # "learned" or "fpfh"
    model_id: str = ""
    timings_ms: dict[str, float] = field(default_factory=dict)
    # constraint_ratio's value; None: measured when first read (with the node's
    # pipeline that is the registering thread, which has time to spare)
    constraint: float | None = None
    # method auto: the FPFH description of the same scan, made when a pair needs it and
    # kept, so a scan that is the target of one pair and the source of the next pays once
    fallback: "ScanFeatures | None" = field(default=None, repr=False)
    # method auto: the scan's points at registration.auto_score_voxel (the choice's score)
    fine: np.ndarray | None = field(default=None, repr=False)
    constraint_radius: float = 0.9  # m, the degeneracy check's normals (3 voxels)
    _constraint_lock: threading.Lock = field(default_factory=threading.Lock, init=False,
                                             repr=False, compare=False)

    @property
    def constraint_ratio(self) -> float:
        """degeneracy.py's ratio of the keypoints' normals; 0: the scene cannot fix a pose.
        Measured once, on first read (its time is ``timings_ms["degeneracy"]``); a second
        thread reading it meanwhile waits for that value."""
        with self._constraint_lock:
            if self.constraint is None:
                from integer_ros.registration.degeneracy import constraint_ratio

                t0 = time.perf_counter()
                self.constraint = constraint_ratio(self.keypoints,
                                                   radius=self.constraint_radius)
                self.timings_ms["degeneracy"] = _ms(t0)
            return self.constraint


@dataclass
class RegistrationResult:
    """Outcome of registering a source scan onto a target scan."""

    T_target_source: np.ndarray  # (4, 4) float64
    converged: bool
    num_inliers: int
    inlier_ratio: float
    num_correspondences: int
    method: str
    model_id: str = ""
    timings_ms: dict[str, float] = field(default_factory=dict)
    yaw_prior_deg: float = 0.0  # the source turn that gave this result (0: none)
    overlap: float = float("nan")  # above-ground overlap (overlap.py); computed with yaw priors
    alternative: int = 0  # 1.. when an SC2-PCR runner-up pose replaced the best one
    first_overlap: float = float("nan")  # overlap of the unchecked (first) pose
    path: str = ""  # the path whose pose this is: "learned" or "fpfh" ("" : not auto)
    # auto, when FPFH ran too: this pose's and the other path's overlap in the choice
    choice_overlap: float = float("nan")
    fallback_overlap: float = float("nan")
    # runner-up poses of this attempt (not serialised; registration.pose_alternatives)
    alternatives: list = field(default_factory=list, repr=False)
    # both scans constrain every direction (degeneracy.py, min_constraint_ratio): part of
    # ``converged``, and what auto's weakness reads of it besides its own inlier bar
    constrained: bool = True

    def to_dict(self) -> dict:
        return {
            "T_target_source": self.T_target_source.tolist(),
            "converged": self.converged,
            "num_inliers": self.num_inliers,
            "inlier_ratio": self.inlier_ratio,
            "num_correspondences": self.num_correspondences,
            "method": self.method,
            "model_id": self.model_id,
            "timings_ms": self.timings_ms,
            "yaw_prior_deg": self.yaw_prior_deg,
            "overlap": self.overlap,
            "alternative": self.alternative,
            "first_overlap": self.first_overlap,
            "path": self.path,
            "choice_overlap": self.choice_overlap,
            "fallback_overlap": self.fallback_overlap,
        }


def _ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


class Registrator:
    """Registers LiDAR scans with the learned student (or FPFH) and SC2-PCR.

    Args:
        cfg: the registration config.
        device: torch device; defaults to ``cfg.model.device``.
    """

    def __init__(self, cfg: RegistratorConfig, device=None):
        import torch

        self.cfg = cfg
        self.device = torch.device(device) if device is not None else resolve_device(
            cfg.model.device)
        if cfg.model.num_threads > 0:
            torch.set_num_threads(cfg.model.num_threads)
        self._lock = threading.Lock()
        self._pair_pool = None  # describe_pair's second thread, made on first use
        self.model = None
        self.model_id = ""
        self.checkpoint_path: Path | None = None
        self.weights_voxel_size: float | None = None  # the loaded checkpoint's, if recorded
        self.method = cfg.registration.method
        if self.method in LEARNED_METHODS:
            from integer_ros.model.checkpoint import resolve_checkpoint

            path = resolve_checkpoint(cfg.model.checkpoint)
            if path is None:
                # No weights configured or bundled: the classical path is the fallback.
                self.method = "fpfh"
            else:
                self.load_weights(path)

    def warm_up(self) -> None:
        """Compile (or load from numba's disk cache) the compiled kernels now, so that a
        long-running caller's first scan does not pay for it (seconds on a new machine)."""
        from integer_ros.model.sparse import kernels
        from integer_ros.registration import match_kernel, neighbourhood, preprocess
        from integer_ros.registration.sc2pcr import bits, consensus_kernel, fit_kernel, upper

        kernels.warm_up()
        preprocess.warm_up()
        neighbourhood.warm_up()
        match_kernel.warm_up()
        bits.warm_up()
        upper.warm_up()
        consensus_kernel.warm_up()
        fit_kernel.warm_up()

    # ------------------------------------------------------------------ weights
    def load_weights(self, path: str | Path) -> str:
        """Validate a checkpoint and swap it in; on any error the current model stays.

        Returns:
            the new model id. Raises CheckpointError when the file is refused.
        """
        from integer_ros.model.checkpoint import (
            checkpoint_id,
            model_from_checkpoint,
            recorded_voxel_size,
        )

        model, meta = model_from_checkpoint(path, self.device)  # raises, keeps the old one
        new_id = checkpoint_id(path)
        with self._lock:
            self.model, self.model_id, self.checkpoint_path = model, new_id, Path(path)
            self.weights_voxel_size = recorded_voxel_size(meta)
            self.method = "auto" if self.cfg.registration.method == "auto" else "learned"
        return new_id

    def voxel_warning(self) -> str | None:
        """A sentence when the loaded weights were trained at another voxel edge than
        ``data.voxel_size`` (their descriptors then degrade), else None."""
        voxel, want = self.weights_voxel_size, self.cfg.data.voxel_size
        if self.model is None or voxel is None or math.isclose(voxel, want, rel_tol=1e-6):
            return None
        return (f"the weights {self.model_id} were trained at {voxel:g} m voxels, "
                f"data.voxel_size is {want:g} m: set data.voxel_size={voxel:g} for them")

    # ------------------------------------------------------------------ description
    def describe(self, points: np.ndarray) -> ScanFeatures:
        """Preprocess one scan and compute its keypoints, features and sample."""
        c = self.cfg
        t0 = time.perf_counter()
        pts = prepare_points(points, c.data.min_range, c.data.max_range, c.data.max_points,
                             seed=c.registration.seed)
        return self._describe_prepared(pts, {"preprocess": _ms(t0)})

    def _describe_prepared(self, pts: np.ndarray, timings: dict[str, float],
                           constraint: float | None = None,
                           classical: bool = False) -> ScanFeatures:
        c = self.cfg
        t0 = time.perf_counter()
        with self._lock:
            model, model_id, method = self.model, self.model_id, self.method
        if method in LEARNED_METHODS and not classical:
            from integer_ros.model.backbone import extract_sampled

            if c.data.level:
                kp, sample, feats = _described_level(model, pts, c.data.voxel_size,
                                                     self._sample, self.device, timings)
            else:
                kp, sample, feats = extract_sampled(model, pts, c.data.voxel_size,
                                                    self._sample, self.device)
            kind = "learned"
        else:
            from integer_ros.registration.fpfh import compute_fpfh_sampled

            # RANSAC matches every keypoint; SC2-PCR the sample, described alone
            kp, sample, feats = compute_fpfh_sampled(
                pts, c.fpfh, None if c.registration.method == "fpfh-ransac" else self._sample)
            kind, model_id = "fpfh", ""
        timings["features"] = _ms(t0)
        return ScanFeatures(pts, kp, feats, sample, kind, model_id, timings, constraint,
                            constraint_radius=3.0 * c.data.voxel_size)

    def _sample(self, n: int) -> np.ndarray:
        """The keypoints of a scan of ``n`` that are matched: a seeded subset of
        ``matching.num_samples``, ascending (all of them when fewer)."""
        num = self.cfg.matching.num_samples
        if n <= num:
            return np.arange(n)
        return np.sort(np.random.default_rng(self.cfg.registration.seed).choice(
            n, num, replace=False))

    def is_current(self, scan: ScanFeatures) -> bool:
        """False when the scan was described with other weights than the loaded ones."""
        with self._lock:
            if self.method in LEARNED_METHODS:
                return scan.kind == "learned" and scan.model_id == self.model_id
            return scan.kind == "fpfh"

    # ------------------------------------------------------------------ registration
    def register(self, source: np.ndarray, target: np.ndarray) -> RegistrationResult:
        """Register two raw ``(N, 3)`` scans; returns T_target_source.

        ``timings_ms["total"]`` is this call's wall time (the stages' sum would count a
        pair described in parallel twice)."""
        t0 = time.perf_counter()
        result = self.register_features(*self.describe_pair(source, target))
        result.timings_ms["total"] = _ms(t0)
        return result

    def describe_pair(self, source: np.ndarray,
                      target: np.ndarray) -> tuple[ScanFeatures, ScanFeatures]:
        """Both raw scans of a pair, each as :meth:`describe` gives it.

        With ``model.parallel_pair``, the learned path on the CPU at one torch thread
        (``model.num_threads: 1``, the register node's), the target is described on a
        second thread while this one describes the source, each scan's constraint ratio
        measured there too: the numba kernels (which release the GIL) and torch's kernels
        of the two scans run on two cores, one thread each. Otherwise the scans are
        described in turn. The descriptions are the same either way.
        """
        if not self._pair_in_parallel():
            return self.describe(source), self.describe(target)
        if self._pair_pool is None:
            from concurrent.futures import ThreadPoolExecutor

            self._pair_pool = ThreadPoolExecutor(1, thread_name_prefix="describe-pair")
        job = self._pair_pool.submit(self._describe_alone, target)
        try:
            described = self._describe_alone(source)
        except BaseException:
            job.exception()  # the target's thread is done before the error leaves
            raise
        return described, job.result()

    def _pair_in_parallel(self) -> bool:
        import torch

        with self._lock:
            learned = self.method in LEARNED_METHODS
        return (self.cfg.model.parallel_pair and learned and self.device.type == "cpu"
                and torch.get_num_threads() == 1)

    def _describe_alone(self, points: np.ndarray) -> ScanFeatures:
        """:meth:`describe` with numba's parallel kernels on this thread only (the other
        scan of the pair has the other core), the constraint ratio measured too."""
        from integer_ros.model.sparse.kernels import numba

        saved = numba.get_num_threads() if numba is not None else 0
        if saved > 1:
            numba.set_num_threads(1)  # thread-local
        try:
            described = self.describe(points)
            _ = described.constraint_ratio  # measured on first read, here while it is idle
            return described
        finally:
            if saved > 1:
                numba.set_num_threads(saved)

    def register_features(self, source: ScanFeatures, target: ScanFeatures) -> RegistrationResult:
        """Register two described scans (see :meth:`describe`).

        With ``registration.yaw_priors_deg`` or ``registration.pose_alternatives`` set, a
        learned result whose above-ground overlap is below
        ``registration.yaw_retry_below_overlap`` is checked against SC2-PCR's distinct
        runner-up poses and retried with the source turned by each prior
        (yaw_priors.py); the largest overlap wins.  With method ``auto`` a weak learned
        result is compared with FPFH + SC2-PCR's (auto.py).
        """
        if self.method == "auto" and source.kind == "learned":
            return self._register_auto(source, target)
        return self._register_checked(source, target)

    def _register_auto(self, source: ScanFeatures, target: ScanFeatures) -> RegistrationResult:
        """The learned result, or FPFH's where the learned one is weak and FPFH's overlaps
        more (auto.py): weakness by the learned keypoints' overlap, the choice by the
        scans' points at ``auto_score_voxel``."""
        from integer_ros.registration.auto import choice_of, fpfh_wins, is_weak

        r = self.cfg.registration
        learned = self._register_checked(source, target)
        learned.path = "learned"
        t0 = time.perf_counter()
        score = self.keypoint_overlap(source, target)
        if math.isnan(learned.overlap):  # the overlap checks did not score it
            learned.overlap = score(learned.T_target_source)
        learned.timings_ms["auto_score"] = _ms(t0)
        learned.timings_ms["total"] += learned.timings_ms["auto_score"]
        if not is_weak(learned, r):
            return learned
        t0 = time.perf_counter()
        fpfh = self.register_classical(source, target)
        fpfh.overlap = score(fpfh.T_target_source)
        fpfh.path = "fpfh"
        choose = self.choice_overlap(source, target, score)
        for res in (learned, fpfh):
            res.choice_overlap = choose(res.T_target_source)
        spent = learned.timings_ms["total"] + _ms(t0)
        if fpfh_wins(learned, fpfh, r.auto_switch_margin, choice_of(r)):
            best, other = fpfh, learned
        else:
            best, other = learned, fpfh
        best.fallback_overlap = other.choice_overlap
        best.timings_ms = {**best.timings_ms, "auto_fallback": _ms(t0), "total": spent}
        return best

    def keypoint_overlap(self, source: ScanFeatures, target: ScanFeatures):
        """The above-ground overlap of the two scans' keypoints as a function of
        ``T_target_source`` (overlap.py): the score of the overlap checks and of auto's
        weakness."""
        from integer_ros.registration.overlap import overlap_scorer

        return overlap_scorer(source.keypoints, target.keypoints,
                              self.cfg.sc2pcr.inlier_threshold,
                              self.cfg.registration.overlap_height)

    def choice_overlap(self, source: ScanFeatures, target: ScanFeatures, keypoint_score=None):
        """auto's choice score as a function of ``T_target_source``: the above-ground
        overlap of the scans' points at ``registration.auto_score_voxel`` (kept on the
        scans), or where that is 0 the keypoint overlap (``keypoint_score``, if made)."""
        r = self.cfg.registration
        if r.auto_score_voxel <= 0:
            if keypoint_score is None:
                keypoint_score = self.keypoint_overlap(source, target)
            return keypoint_score
        from integer_ros.model.sparse.tensor import voxelize_fast
        from integer_ros.registration.overlap import overlap_scorer

        for scan in (source, target):
            if scan.fine is None:
                scan.fine = scan.points[voxelize_fast(scan.points, r.auto_score_voxel)[1]]
        return overlap_scorer(source.fine, target.fine, r.auto_score_voxel, r.overlap_height)

    def register_classical(self, source: ScanFeatures,
                           target: ScanFeatures) -> RegistrationResult:
        """FPFH + SC2-PCR on two described scans (their FPFH descriptions made once, kept
        on the scans): auto's fallback path."""
        return self._register_once(self._classical(source), self._classical(target))

    def _classical(self, scan: ScanFeatures) -> ScanFeatures:
        """The FPFH description of a described scan (made once, kept on the scan)."""
        if scan.fallback is None:
            scan.fallback = self._describe_prepared(scan.points, {},
                                                    constraint=scan.constraint_ratio,
                                                    classical=True)
        return scan.fallback

    def _register_checked(self, source: ScanFeatures,
                          target: ScanFeatures) -> RegistrationResult:
        """One path's registration with its overlap checks (yaw priors, runner-ups)."""
        r = self.cfg.registration
        checked = (r.yaw_priors_deg or r.pose_alternatives) and source.kind == "learned"
        result = self._register_once(source, target, r.pose_alternatives if checked else 0)
        if not checked:
            return result
        from integer_ros.geometry import transform_points
        from integer_ros.registration.yaw_priors import pick_alternative, search_yaw_priors

        t0 = time.perf_counter()
        score = self.keypoint_overlap(source, target)
        result.overlap = result.first_overlap = score(result.T_target_source)
        weak = result.overlap < r.yaw_retry_below_overlap
        if weak:
            pick_alternative(result, score, r.yaw_switch_margin)  # empties the runner-ups
        result.alternatives = []
        result.timings_ms["overlap"] = _ms(t0)  # the runner-ups' scores included
        result.timings_ms["total"] += result.timings_ms["overlap"]
        if not weak or not r.yaw_priors_deg:
            return result

        def attempt(yaw_deg: float, T_turned_source: np.ndarray) -> RegistrationResult:
            turned = self._describe_prepared(transform_points(T_turned_source, source.points),
                                             {}, constraint=source.constraint_ratio)
            return self._register_once(turned, target, r.pose_alternatives)

        best = search_yaw_priors(result, r.yaw_priors_deg, attempt, score, r.yaw_switch_margin)
        best.first_overlap = result.first_overlap
        return best

    def _register_once(self, source: ScanFeatures, target: ScanFeatures,
                       alternatives: int = 0) -> RegistrationResult:
        if source.kind != target.kind:
            raise ValueError("source and target were described by different methods")
        timings = {"features_source": source.timings_ms.get("features", 0.0),
                   "features_target": target.timings_ms.get("features", 0.0)}
        if len(source.sample) < 3 or len(target.sample) < 3:
            return self._failed(source, 0, timings)
        if self.cfg.registration.method == "fpfh-ransac" and source.kind == "fpfh":
            return self._register_ransac(source, target, timings)
        t0 = time.perf_counter()
        src_xyz, tgt_xyz = self.correspondences(source, target)
        timings["matching"] = _ms(t0)
        t0 = time.perf_counter()
        from integer_ros.registration.sc2pcr.estimator import sc2pcr

        est = sc2pcr(src_xyz, tgt_xyz, self.cfg.sc2pcr, alternatives=alternatives)
        timings["sc2pcr"] = _ms(t0)
        T = np.asarray(est.T_target_source, dtype=np.float64)
        T = self._maybe_icp(source, target, T, timings)
        result = self._result(source, T, int(est.num_inliers), len(src_xyz), timings,
                              target=target)
        result.alternatives = est.alternatives
        return result

    # ------------------------------------------------------------------ pieces
    def correspondences(self, source: ScanFeatures, target: ScanFeatures):
        """The matched keypoints of the two scans' samples: ``(K, 3)`` source and target
        tensors on the registrator's device (the estimator's input)."""
        import torch

        from integer_ros.registration.matching import match_features

        m = self.cfg.matching
        fs = _as_tensor(source.feats, self.device)
        ft = _as_tensor(target.feats, self.device)
        si, ti, _score = match_features(fs, ft, mode=m.mode, topk=m.topk)
        si = source.sample[si.cpu().numpy()]
        ti = target.sample[ti.cpu().numpy()]
        return (torch.as_tensor(source.keypoints[si], device=self.device),
                torch.as_tensor(target.keypoints[ti], device=self.device))

    def _register_ransac(self, source, target, timings) -> RegistrationResult:
        from integer_ros.registration.fpfh import fpfh_ransac

        t0 = time.perf_counter()
        T, inliers, _fitness = fpfh_ransac(source.keypoints[source.sample], source.feats,
                                           target.keypoints[target.sample], target.feats,
                                           self.cfg.ransac,
                                           seed=self.cfg.registration.seed)
        timings["ransac"] = _ms(t0)
        T = self._maybe_icp(source, target, np.asarray(T, dtype=np.float64), timings)
        return self._result(source, T, int(inliers), len(source.sample), timings,
                            method="fpfh-ransac", target=target)

    def _maybe_icp(self, source, target, T, timings):
        if not self.cfg.registration.icp_refine:
            return T
        from integer_ros.registration.icp import refine_point_to_plane

        t0 = time.perf_counter()
        T = refine_point_to_plane(source.points, target.points, T,
                                  self.cfg.registration.icp_threshold,
                                  self.cfg.data.voxel_size)
        timings["icp"] = _ms(t0)
        return T

    def _result(self, source, T, inliers, n_corr, timings, method=None,
                target=None) -> RegistrationResult:
        r = self.cfg.registration
        ratio = inliers / n_corr if n_corr else 0.0
        # many inliers on a plane or in a corridor agree with a whole family of poses:
        # a count alone would call a wrong one converged
        t0 = time.perf_counter()  # the first read of a scan's ratio measures it
        constrained = min(source.constraint_ratio, target.constraint_ratio
                          if target is not None else 1.0) >= r.min_constraint_ratio
        timings["degeneracy"] = _ms(t0)
        converged = inliers >= r.min_inliers and ratio >= r.min_inlier_ratio and constrained
        return RegistrationResult(T, bool(converged), inliers, float(ratio), n_corr,
                                  method or source.kind + "+sc2pcr", source.model_id,
                                  _with_total(timings), constrained=bool(constrained))

    def _failed(self, source, n_corr, timings) -> RegistrationResult:
        return RegistrationResult(np.eye(4), False, 0, 0.0, n_corr, source.kind,
                                  source.model_id, _with_total(timings), constrained=False)


def _described_level(model, pts: np.ndarray, voxel_size: float, choose, device,
                     timings: dict[str, float]):
    """``extract_sampled`` of the scan levelled (level.py), the keypoints turned back
    into the scan's frame; ``timings["level"]`` the cost of levelling it (a part of the
    scan's ``features`` time)."""
    from integer_ros.model.backbone import extract_sampled
    from integer_ros.registration.level import levelled

    t0 = time.perf_counter()
    turned, rot = levelled(pts, voxel_size)
    timings["level"] = _ms(t0)
    kp, sample, feats = extract_sampled(model, turned, voxel_size, choose, device)
    if rot is not None:
        kp = (kp @ rot.astype(np.float32)).astype(np.float32, copy=False)
    return kp, sample, feats


def _with_total(timings: dict[str, float]) -> dict[str, float]:
    """``timings`` with ``total``, the sum of its stages (every result carries one)."""
    timings["total"] = sum(v for k, v in timings.items() if k != "total")
    return timings


def _as_tensor(x, device):
    import torch

    if isinstance(x, torch.Tensor):
        return x.to(device)
    return torch.as_tensor(np.ascontiguousarray(x), device=device)
