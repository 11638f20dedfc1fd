"""The adapter: buffer + schedule + the shared teacher-student step + guard + probe +
checkpoints. The node hands every arriving scan to :meth:`Adapter.add_scan`; one worker
thread calls :meth:`Adapter.train_step` and :meth:`Adapter.close_interval`::

    scan -> range crop -> ScanBuffer (max scans, max MiB; oldest out; thinned on first use)
    first step: the probe set is fixed (pairs spread in time gap, FPFH references) and
                the start weights are scored on it: the first best
    step: gap_s ~ U[gap_min_s, top_s] -> pairs by stamps -> TeacherStudentStep.step
    every adapt.checkpoint_every steps:
        schedule: top_s grows (healthy pseudo-labels) or shrinks (degraded)
        guard refuses (pseudo-labels collapsed)        -> roll back to the best
        probe score >= best + margin                   -> adapt-<step>.pt, published
        probe score <  best + rollback_below           -> roll back to the best
        otherwise                                      -> train on, nothing published

Only published checkpoints are written, so the newest file of ``adapt.out_dir`` is the
best so far and a restart resumes from it.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from integer_ros.errors import CheckpointError, ConfigError
from integer_ros.train.adapt.buffer import BufferedScan, ScanBuffer, ScanPick, split_segments
from integer_ros.train.adapt.config import AdaptNodeConfig
from integer_ros.train.adapt.guard import Verdict, inliers_by_gap, judge
from integer_ros.train.adapt.history import IntervalRecord, ScoreHistory
from integer_ros.train.adapt.probe import (
    PROBE_FILE,
    ProbePair,
    ProbeScore,
    load_probe,
    save_probe,
    score_model,
    select_probe,
)
from integer_ros.train.adapt.rotation import CheckpointRotation
from integer_ros.train.adapt.schedule import GapSchedule, interval_health
from integer_ros.train.data import crop_scan, step_rng, thin_cropped

ADAPT_STREAM = 22  # rng stream of the buffer's pair picks (data.py: 1, 2; step.py: 12)
PROBE_RETRY_INTERVALS = 10  # not given: an empty probe set is chosen again this often
PROBE_GRACE_S = 10.0  # not given: wall-clock wait beyond probe span before choosing anyway
NAN = float("nan")


@dataclass
class IntervalOutcome:
    """What :meth:`Adapter.close_interval` did."""

    verdict: Verdict
    path: Path | None  # the checkpoint written and to publish, else None
    step: int
    decision: str = ""  # see IntervalRecord.decision
    score: ProbeScore | None = None
    best: float = NAN


class Adapter:
    """Not thread-safe except :meth:`add_scan`: one worker calls the rest.

    Args:
        cfg: the node's config.
        device: torch device of the networks (``torch.device``).
    """

    def __init__(self, cfg: AdaptNodeConfig, device) -> None:
        a = cfg.adapt
        self.cfg, self.device, self.train_cfg = cfg, device, cfg.train_config()
        self.buffer = ScanBuffer(a.buffer_max_scans, a.buffer_max_mb, a.max_scan_interval)
        self.rotation = CheckpointRotation(a.out_dir, a.keep_last)
        self.history = ScoreHistory(a.out_dir)
        self.interval: list = []  # StepStats since the last decision
        self.interval_gaps: list[float] = []  # their pair gaps (s)
        self.last_stats = None
        self.last_verdict: Verdict | None = None
        self.last_outcome: IntervalOutcome | None = None
        self.rejections = self.checkpoints_written = self.steps_this_run = 0
        self.rollbacks = 0
        self.reference_inliers: dict[int, float] = {}  # per gap class, see judge()
        self.skipped: list[str] = []  # unreadable checkpoints passed over at start
        self._step_times: deque[float] = deque(maxlen=50)
        self.start_weights = ""  # what the run started from: a path, or "none"
        self.probe: list[ProbePair] | None = None  # None: not chosen yet
        self.best_score = NAN
        self.best_probe: ProbeScore | None = None
        self.schedule = GapSchedule(cfg.schedule)
        self._probe_misses = 0
        self._first_scan_t: float | None = None  # monotonic time of the first buffered scan
        self.ts, self.accepted, self.resumed_from, self.start_weights = self._start()

    # ------------------------------------------------------------------ start / resume
    def _start(self):
        """Resume from out_dir's newest readable checkpoint, else start from model.checkpoint."""
        from integer_ros.train.step import TeacherStudentStep

        self.rotation.clean_temp()
        found = self.rotation.checkpoints()
        if found and not self.cfg.adapt.resume:
            raise ConfigError(f"adapt.out_dir {self.rotation.folder} holds checkpoints of an "
                              "earlier run; set adapt.resume true or choose another out_dir")
        for path in found:
            try:
                ts = TeacherStudentStep.resume(path, self.train_cfg, self.device, total_steps=0)
                extra = _extra(path)
            except (CheckpointError, KeyError, RuntimeError, ValueError) as err:
                self.skipped.append(f"{path.name}: {err}")
                continue
            self._restore(extra)
            return ts, path, path, str(extra.get("start_weights", ""))
        if found:
            raise CheckpointError(f"no readable checkpoint in {self.rotation.folder} "
                                  f"({'; '.join(self.skipped)}); move them away to start anew")
        ts, self.start_weights = self._fresh()
        first = ts.save(self.rotation.path(ts.step_count), extra=self._extra())
        return ts, first, None, self.start_weights  # first: the best until one beats it

    def _restore(self, extra: dict) -> None:
        ref = extra.get("guard_reference")
        self.reference_inliers = ({int(k): float(v) for k, v in ref.items()}
                                  if isinstance(ref, dict) else {})
        self.rejections = int(extra.get("rejections", 0))
        self.rollbacks = int(extra.get("rollbacks", 0))
        self.best_score = float(extra.get("probe_best", NAN))
        if extra.get("schedule_top_s") is not None:
            self.schedule = GapSchedule(self.cfg.schedule, float(extra["schedule_top_s"]))
        path = self.rotation.folder / PROBE_FILE
        if self.cfg.probe.pairs and path.is_file() and np.isfinite(self.best_score):
            self.probe = load_probe(path)

    def _fresh(self):
        from integer_ros.model.checkpoint import (
            BUNDLED,
            bundled_checkpoint_path,
            resolve_checkpoint,
        )
        from integer_ros.train.step import TeacherStudentStep, build_model

        spec = self.cfg.model.checkpoint.strip()
        if spec in BUNDLED and not bundled_checkpoint_path(spec).is_file():
            raise CheckpointError(f"model.checkpoint '{spec}': no bundled weights at "
                                  f"{bundled_checkpoint_path(spec)}; give a checkpoint path "
                                  "(or 'none' for a random start)")
        path = resolve_checkpoint(spec)
        if path is None:
            model = build_model(self.cfg.model, self.cfg.seed, self.device)
            return TeacherStudentStep.from_model(self.train_cfg, model, self.device, 0), "none"
        return (TeacherStudentStep.resume(path, self.train_cfg, self.device, total_steps=0),
                str(path))

    def _extra(self, verdict: Verdict | None = None, score: ProbeScore | None = None) -> dict:
        from integer_ros.config import to_dict

        return {"role": "adapt", "adapt": to_dict(self.cfg.adapt),
                "guard_config": to_dict(self.cfg.guard),
                "guard": asdict(verdict) if verdict else {},
                "probe": score.as_dict() if score else {}, "probe_best": self.best_score,
                "schedule_top_s": self.schedule.top_s,
                "guard_reference": self.reference_inliers, "rejections": self.rejections,
                "rollbacks": self.rollbacks, "start_weights": self.start_weights}

    # ------------------------------------------------------------------ data
    def add_scan(self, stamp_ns: int, points: np.ndarray) -> int:
        """Range-crop a raw ``(N, 3)`` scan and buffer it; returns the points kept (0: none).

        The thinning waits until a pair uses the scan: a step uses 2-3 scans while ~25
        arrive at 10 Hz, and thinning them all on arrival took a third of a core from the
        training (VLP-16, 2-core CPU).
        """
        pts = crop_scan(points, self.cfg.data.min_range, self.cfg.data.max_range)
        if len(pts):
            thinned = self.cfg.adapt.store_voxel_size <= 0
            self.buffer.add(stamp_ns, self._levelled(pts) if thinned else pts, thinned=thinned)
            if self._first_scan_t is None:
                self._first_scan_t = time.monotonic()
        return len(pts)

    def _points(self, scan: BufferedScan) -> np.ndarray:
        """The scan as the offline frame store leaves it (thinned here, once)."""
        size = self.cfg.adapt.store_voxel_size
        return self.buffer.thin(scan, lambda p: self._levelled(thin_cropped(p, size)))

    def _levelled(self, points: np.ndarray) -> np.ndarray:
        """With ``data.level`` the scan levelled as the register node describes it
        (registration/level.py): the network learns the scans it will describe."""
        if not self.cfg.data.level:
            return points
        from integer_ros.registration.level import levelled

        return levelled(points, self.cfg.data.voxel_size)[0]

    @property
    def step(self) -> int:
        return self.ts.step_count

    def done(self) -> bool:
        return 0 < self.cfg.adapt.max_steps <= self.step

    def probe_span_s(self) -> float:
        """The time a segment must span before the probe set is chosen."""
        p = self.cfg.probe
        return p.min_span_s if p.min_span_s > 0 else self.cfg.schedule.gap_max_s

    def ready(self) -> bool:
        """Enough scans for a step (and for the probe set), max_steps not reached."""
        if self.done() or len(self.buffer) < self.cfg.adapt.min_scans:
            return False
        if self.buffer.max_gap() < 1:
            return False
        if self.probe is not None or not self.cfg.probe.pairs:
            return True
        need = self.probe_span_s()
        full = len(self.buffer) >= self.buffer.max_scans  # a short segment is all there is
        # a stream that stopped short of the span (a short bag, a benchmark's few scans):
        # after the span's wall time plus PROBE_GRACE_S, the probe takes what there is
        waited = (self._first_scan_t is not None
                  and time.monotonic() - self._first_scan_t >= need + PROBE_GRACE_S)
        return full or waited or self.buffer.span_s() >= need - 1e-3

    # ------------------------------------------------------------------ probe
    def choose_probe(self) -> list[ProbePair]:
        """Fix the probe set from the longest buffered segment and score the best on it
        (the start weights, or the resumed checkpoint); written to ``probe.npz``."""
        segs = split_segments(self.buffer.snapshot())
        seg = max(segs, key=lambda s: s[-1].stamp_ns - s[0].stamp_ns) if segs else []
        self.probe = select_probe(seg, self._points, self.cfg)
        self.rotation.folder.mkdir(parents=True, exist_ok=True)
        save_probe(self.rotation.folder / PROBE_FILE, self.probe)
        score = score_model(self.probe, self.ts.student, self.cfg, self.device)
        self.best_score, self.best_probe = score.score, score
        self._record("start", "probe set fixed; the start weights' score", None, score, [],
                     True, "")
        return self.probe

    # ------------------------------------------------------------------ training
    def train_step(self):
        """One teacher-student step on pairs from the buffer; None when none can be formed."""
        c = self.cfg
        if self.probe is None and c.probe.pairs:
            self.choose_probe()
        rng = step_rng(c.seed, ADAPT_STREAM, self.step)
        gap_s = self.schedule.draw(rng)
        picks = self.buffer.pick(gap_s, c.pairs.batch_size, rng)
        if not picks:
            return None
        frames = max(p.frames for p in picks)
        stats = self.ts.step([self._pair(p) for p in picks], gap=frames)
        self.interval.append(stats)
        self.interval_gaps += [p.seconds for p in picks]
        self.last_stats = stats
        self.steps_this_run += 1
        self._step_times.append(time.monotonic())
        return stats

    def _pair(self, pick: ScanPick):
        """A training pair; with the motion gate on, far pairs carry their probe scan
        (the gate counts frames: its probe is a scan ``probe_gap`` frames on)."""
        from integer_ros.train.data import ScanPair
        from integer_ros.train.motion_gate import needs_probe

        g = self.cfg.motion_gate
        probe = (self.buffer.after(pick.source, g.probe_gap) if needs_probe(pick.frames, g)
                 else None)
        return ScanPair(self._points(pick.source), self._points(pick.target), gap=pick.frames,
                        probe=None if probe is None else self._points(probe),
                        probe_gap=g.probe_gap if probe is not None else 0)

    def interval_due(self) -> bool:
        """A full interval, or a non-finite loss (no point training on from NaN weights)."""
        last = self.interval[-1].loss if self.interval else 0.0
        return len(self.interval) >= self.cfg.adapt.checkpoint_every or not np.isfinite(last)

    # ------------------------------------------------------------------ decisions
    def close_interval(self) -> IntervalOutcome | None:
        """Guard and score the interval; publish, train on, or roll back to the best.

        None when no step was made since the last decision.
        """
        if not self.interval:
            return None
        import torch

        finite = all(bool(torch.isfinite(p).all()) for p in self.ts.student.parameters())
        verdict = judge(self.interval, finite, self.cfg.guard, self.reference_inliers)
        interval, gaps = self.interval, self.interval_gaps
        self.interval, self.interval_gaps, self.last_verdict = [], [], verdict
        healthy = self.schedule.update(interval_health(interval))
        score, path = None, None
        if not verdict.accepted:
            decision, reason = "refused", verdict.reason
            self.rejections += 1
        else:
            for b, v in inliers_by_gap(interval).items():  # gap classes seen the first time
                self.reference_inliers.setdefault(b, v)
            decision, reason, score = self._probe_decision()
        if decision == "published":
            path = self.ts.save(self.rotation.path(self.step), extra=self._extra(verdict, score))
            self.accepted = path
            self.checkpoints_written += 1
            self.rotation.prune()
        elif decision in ("refused", "rolled back"):
            self.rollbacks += 1
            self._roll_back()
        self._record(decision, reason, verdict, score, gaps, healthy, str(path or ""))
        self.last_outcome = IntervalOutcome(verdict, path, self.step, decision, score,
                                            self.best_score)
        return self.last_outcome

    def _probe_decision(self) -> tuple[str, str, ProbeScore | None]:
        """After an accepted interval: what the probe says about the student."""
        p = self.cfg.probe
        if not p.pairs:
            return "published", "no probe (probe.pairs 0)", None
        if not self.probe:
            self._probe_misses += 1
            if self._probe_misses % PROBE_RETRY_INTERVALS == 0:  # the buffer holds new scans
                self.choose_probe()
            return "kept training", "no probe pair has a trusted FPFH reference", None
        score = score_model(self.probe, self.ts.student, self.cfg, self.device)
        best = self.best_score
        if score.score >= best + p.margin:
            self.best_score, self.best_probe = score.score, score
            return "published", f"probe {score.score:.3f} >= best {best:.3f} + {p.margin:g}", score
        if score.score < best + p.rollback_below:
            return "rolled back", (f"probe {score.score:.3f} < best {best:.3f} + "
                                   f"probe.rollback_below {p.rollback_below:g}"), score
        return "kept training", (f"probe {score.score:.3f} within probe.margin {p.margin:g} "
                                 f"of best {best:.3f}"), score

    def _record(self, decision, reason, verdict, score, gaps, healthy, checkpoint) -> None:
        v, s = verdict, score
        self.history.add(IntervalRecord(
            step=self.step, time_s=time.time(), decision=decision, reason=reason,
            probe_score=s.score if s else NAN, probe_agree=s.agree if s else NAN,
            probe_inlier_ratio=s.inlier_ratio if s else NAN, best_score=self.best_score,
            teacher_inliers=v.teacher_inliers if v else NAN, labelled=v.labelled if v else NAN,
            loss=v.loss if v else NAN, healthy=bool(healthy),
            schedule_top_s=self.schedule.top_s,
            mean_gap_s=float(np.mean(gaps)) if gaps else NAN, checkpoint=checkpoint))

    def _roll_back(self) -> None:
        """Weights, teacher and optimizer of the best checkpoint; the step count goes on
        (fresh pairs and randomness)."""
        from integer_ros.model.checkpoint import load_checkpoint

        state = load_checkpoint(self.accepted, self.device)
        self.ts.load_state_dict({"student": state["weights"],
                                 "teacher": state["extra"]["teacher"],
                                 "optimizer": state["optimizer"], "step": self.step})

    def steps_per_minute(self) -> float:
        t = list(self._step_times)
        return 60.0 * (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0


def _extra(path: Path) -> dict:
    """The checkpoint's ``extra`` (an adapt checkpoint must hold the teacher)."""
    from integer_ros.model.checkpoint import load_checkpoint

    extra = load_checkpoint(path)["extra"]
    if extra.get("stage") != "ts" or "teacher" not in extra:
        raise CheckpointError(f"{path} is not an adapt checkpoint (no teacher state)")
    return extra


def apply_torch_settings(cfg: AdaptNodeConfig, device) -> None:
    """Threads and deterministic algorithms for the process that adapts (the node's)."""
    import torch

    if cfg.model.num_threads > 0:
        torch.set_num_threads(cfg.model.num_threads)
    torch.use_deterministic_algorithms(cfg.deterministic, warn_only=device.type != "cpu")
