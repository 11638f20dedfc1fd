"""Online self-adaptation: the pure core of the ``adapt`` node (no rclpy).

The node hands every arriving scan to :meth:`Adapter.add_scan` and lets one worker
thread call :meth:`Adapter.train_step` and :meth:`Adapter.close_interval`::

    scan -> range crop + voxel thinning -> ScanBuffer (max scans, max MiB; oldest out)
    step s: gap = ramp_gap(s) -> pairs from the buffer -> TeacherStudentStep.step
    every adapt.checkpoint_every steps: guard(interval stats)
        passes -> adapt-<step>.pt written atomically (keep the last K), announced
        fails  -> counted; training rolls back to the last accepted checkpoint

The training step is the offline trainer's :class:`~integer_ros.train.step.TeacherStudentStep`
(FGCM with PBSA, ABCont, MDS, EMA teacher): one implementation. A restart resumes from
the newest readable checkpoint of ``adapt.out_dir``, so a kill loses at most one interval.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from itertools import groupby
from pathlib import Path
from threading import Lock

import numpy as np

from integer_ros.config import (QOS_CHOICES, DataConfig, MatchingConfig, ModelConfig, SC2PCRConfig,
                     load_config)
from integer_ros.config import require as _check
from integer_ros.errors import CheckpointError, ConfigError
from integer_ros.train.config import (ABContConfig, FGCConfig, FramesConfig, LogConfig, MDSConfig,
                           MotionGateConfig, PairsConfig, PBSAConfig, RegLossConfig, STIConfig,
                           TeacherStudentConfig, TrainConfig)
from integer_ros.train.data import crop_scan, draw_gaps, pair_starts, ramp_gap, step_rng, thin_cropped

ADAPT_STREAM = 22  # rng stream of the buffer's pair picks (data.py: 1, 2; step.py: 12)
PREFIX, SUFFIX = "adapt-", ".pt"
MIB = 1 << 20




# --------------------------------------------------------------------------- schema

@dataclass
class AdaptSection:
    """Buffer, checkpoints and resume of online adaptation (parameters ``adapt.*``)."""

    out_dir: str = "results/adapt"  # checkpoints adapt-<step>.pt; a restart resumes from here
    resume: bool = True  # continue from the newest checkpoint in out_dir (false: it must be empty)
    checkpoint_every: int = 50  # steps per interval: guard, then checkpoint + announcement
    keep_last: int = 3  # accepted checkpoints kept in out_dir (older ones are deleted)
    max_steps: int = 0  # stop training at this total step count; 0 = never
    # not given: 300 scans (30 s at 10 Hz) offer every gap up to pairs.gap_max many times
    buffer_max_scans: int = 300
    buffer_max_mb: float = 512.0  # MiB of buffered points; the oldest scans leave first
    # as frames.store_voxel_size of offline training: one point per 0.15 m cell
    store_voxel_size: float = 0.15
    # not given: a larger stamp step, or a step back (a looped bag), starts a new segment;
    # no pair spans two segments
    max_scan_interval: float = 1.0
    min_scans: int = 10  # not given: buffered scans before the first step (~1 s at 10 Hz)

    def __post_init__(self) -> None:
        _check(self.checkpoint_every >= 1 and self.keep_last >= 1,
               "adapt.checkpoint_every and adapt.keep_last must be >= 1")
        _check(self.max_steps >= 0, "adapt.max_steps must be >= 0")
        _check(self.buffer_max_scans >= 2 and self.buffer_max_mb > 0,
               "adapt: need buffer_max_scans >= 2 and buffer_max_mb > 0")
        _check(2 <= self.min_scans <= self.buffer_max_scans,
               "adapt: need 2 <= min_scans <= buffer_max_scans")
        _check(self.store_voxel_size >= 0 and self.max_scan_interval > 0,
               "adapt: need store_voxel_size >= 0 and max_scan_interval > 0")
        _check(bool(self.out_dir.strip()), "adapt.out_dir must not be empty")


@dataclass
class GuardConfig:
    """When an interval's update is refused (parameters ``guard.*``)."""

    # fgc.min_inliers: below this the teacher's pose is not trusted and a pair gives no labels
    min_teacher_inliers: float = 30.0
    min_labelled: float = 0.5  # not given: share of the interval's pairs that got labels
    # not given: mean inliers below this share of the first accepted interval's at the
    # same frame gaps = collapse (judge() compares like gaps: far pairs have fewer inliers)
    min_inliers_vs_first: float = 0.5

    def __post_init__(self) -> None:
        _check(self.min_teacher_inliers >= 0 and 0 <= self.min_labelled <= 1,
               "guard: need min_teacher_inliers >= 0 and 0 <= min_labelled <= 1")
        _check(0 <= self.min_inliers_vs_first <= 1, "guard.min_inliers_vs_first must be in [0, 1]")


@dataclass
class AdaptNodeSection:
    """The adapt node's ROS-side behaviour (parameters ``node.*``)."""

    qos: str = "sensor_data"  # input QoS: "sensor_data" (best effort, depth 5) | "reliable"
    reliable_depth: int = 100  # history depth of the reliable input profile
    weights_topic: str = "/integer_ros/weights"  # accepted checkpoints are announced here; "" off
    diagnostics_period: float = 1.0  # s

    def __post_init__(self) -> None:
        _check(self.qos in QOS_CHOICES, f"node.qos '{self.qos}': use one of "
               f"{', '.join(QOS_CHOICES)}")
        _check(self.reliable_depth >= 1, "node.reliable_depth must be >= 1")
        _check(self.diagnostics_period > 0, "node.diagnostics_period must be > 0")


@dataclass
class AdaptNodeConfig:
    """Everything the adapt node reads: the training sections it uses, adapt, guard, node.

    The sections are the offline trainer's classes (integer_ros/train/config.py) with
    their defaults. Online: the lr is constant (``optim.final_lr_ratio`` unused), the
    student starts as the loaded weights (``teacher_student.student_init`` unused) and
    ``teacher_student.steps`` is the length of the gap ramp.
    """

    seed: int = 0  # pair picks and every step's sampling are functions of (seed, step)
    deterministic: bool = True  # torch deterministic algorithms (as offline training)
    data: DataConfig = field(default_factory=DataConfig)
    # "default": the bundled weights; "none": a seeded random start; or a checkpoint path
    model: ModelConfig = field(default_factory=ModelConfig)
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    sc2pcr: SC2PCRConfig = field(default_factory=SC2PCRConfig)
    # uniform gaps and the motion gate, as the shipped recipe (config/train_kitti.yaml)
    pairs: PairsConfig = field(default_factory=lambda: PairsConfig(gap_sampling="uniform"))
    teacher_student: TeacherStudentConfig = field(default_factory=TeacherStudentConfig)
    loss: RegLossConfig = field(default_factory=RegLossConfig)
    fgc: FGCConfig = field(default_factory=FGCConfig)
    pbsa: PBSAConfig = field(default_factory=PBSAConfig)
    abcont: ABContConfig = field(default_factory=ABContConfig)
    mds: MDSConfig = field(default_factory=MDSConfig)
    motion_gate: MotionGateConfig = field(default_factory=lambda: MotionGateConfig(enabled=True))
    adapt: AdaptSection = field(default_factory=AdaptSection)
    guard: GuardConfig = field(default_factory=GuardConfig)
    node: AdaptNodeSection = field(default_factory=AdaptNodeSection)

    def train_config(self) -> TrainConfig:
        """The TrainConfig the shared step reads (and checkpoints record)."""
        shared = {f: getattr(self, f) for f in (
            "seed", "deterministic", "data", "model", "matching", "sc2pcr", "pairs",
            "teacher_student", "loss", "fgc", "pbsa", "abcont", "mds", "motion_gate")}
        frames = FramesConfig(store_voxel_size=self.adapt.store_voxel_size)
        return TrainConfig(**shared, frames=frames, sti=STIConfig(enabled=False, steps=0),
                           log=LogConfig(progress=False))  # no stage 1 online


def load_adapt_config(path: str | Path | None = None,
                      overrides: list[str] | None = None) -> AdaptNodeConfig:
    """Defaults <- YAML (plain or ``adapt: ros__parameters:``) <- ``key=value``."""
    return load_config(AdaptNodeConfig, path, overrides, node_name="adapt")


# --------------------------------------------------------------------------- buffer

def thin_scan(points: np.ndarray, data: DataConfig, voxel_size: float) -> np.ndarray:
    """What the offline frame store keeps of a scan: range crop, one point per voxel."""
    return thin_cropped(crop_scan(points, data.min_range, data.max_range), voxel_size)


@dataclass
class BufferedScan:
    stamp_ns: int
    points: np.ndarray  # (N, 3) float32, range-cropped; thinned once ``thinned``
    segment: int  # scans of one segment are consecutive in time; pairs never span two
    thinned: bool = True


class ScanBuffer:
    """The most recent scans, bounded by count and by MiB; the oldest leave first.

    Thread-safe: the subscription adds while the worker picks pairs.
    """

    def __init__(self, max_scans: int, max_mb: float, max_interval_s: float) -> None:
        self.max_scans, self.max_bytes = max_scans, int(max_mb * MIB)
        self.max_interval_ns = int(max_interval_s * 1e9)
        self.evicted = 0
        self._scans: deque[BufferedScan] = deque()
        self._bytes = 0
        self._segment = 0
        self._lock = Lock()

    def add(self, stamp_ns: int, points: np.ndarray, thinned: bool = True) -> None:
        """Append a scan; evicts the oldest beyond the caps (the newest always stays).

        ``thinned=False``: :meth:`thin` thins it the first time a pair uses it.
        """
        with self._lock:
            last = self._scans[-1].stamp_ns if self._scans else None
            if last is not None and not 0 < stamp_ns - last <= self.max_interval_ns:
                self._segment += 1
            self._scans.append(BufferedScan(int(stamp_ns), points, self._segment, thinned))
            self._bytes += points.nbytes
            while len(self._scans) > 1 and (len(self._scans) > self.max_scans
                                            or self._bytes > self.max_bytes):
                self._bytes -= self._scans.popleft().points.nbytes
                self.evicted += 1

    def thin(self, scan: BufferedScan, fn) -> np.ndarray:
        """``scan``'s thinned points: ``fn(points)`` the first time (outside the lock; the
        buffer's byte count follows while the scan is still in it)."""
        if scan.thinned:
            return scan.points
        pts = fn(scan.points)
        with self._lock:
            if not scan.thinned:
                if any(s is scan for s in self._scans):
                    self._bytes += pts.nbytes - scan.points.nbytes
                scan.points, scan.thinned = pts, True
        return scan.points

    def __len__(self) -> int:
        with self._lock:
            return len(self._scans)

    @property
    def megabytes(self) -> float:
        with self._lock:
            return self._bytes / MIB

    @property
    def fill(self) -> float:
        """How full the buffer is: the larger of its two caps' shares."""
        with self._lock:
            return max(len(self._scans) / self.max_scans, self._bytes / self.max_bytes)

    def segments(self) -> list[int]:
        """Lengths of the buffered segments, oldest first."""
        with self._lock:
            segs = [s.segment for s in self._scans]
        return _run_lengths(segs)

    def max_gap(self) -> int:
        """The largest frame gap a pair can have now (0: no pair possible)."""
        return max((n - 1 for n in self.segments()), default=0)

    def pick(self, gap: int, batch_size: int, stride: int,
             rng: np.random.Generator) -> list[tuple[BufferedScan, BufferedScan]]:
        """``batch_size`` pairs ``(source, target)`` ``gap`` scans apart, target newer.

        Starts are every ``stride``-th scan of a segment (the offline schedule's
        :func:`~integer_ros.train.data.pair_starts`); [] when no segment is long enough.
        """
        with self._lock:
            scans = list(self._scans)
        cand, first = [], 0
        for n in _run_lengths([s.segment for s in scans]):
            cand += [first + int(a) for a in pair_starts(n, gap, stride)]
            first += n
        if not cand or gap < 1:
            return []
        pick = rng.choice(len(cand), size=batch_size, replace=len(cand) < batch_size)
        return [(scans[cand[k]], scans[cand[k] + gap]) for k in pick]

    def after(self, scan: BufferedScan, frames: int) -> BufferedScan | None:
        """The scan ``frames`` after ``scan`` in its segment (None: gone or not there)."""
        with self._lock:
            scans = list(self._scans)
        for i, s in enumerate(scans):
            if s is scan:
                j = i + frames
                ok = j < len(scans) and scans[j].segment == scan.segment
                return scans[j] if ok else None
        return None


def _run_lengths(values: list[int]) -> list[int]:
    """Lengths of the runs of equal consecutive values: [0, 0, 1] -> [2, 1]."""
    return [len(list(g)) for _, g in groupby(values)]


def scheduled_gap(step: int, cfg: AdaptNodeConfig, max_gap: int) -> int:
    """EYOC's progressive gap at ``step`` (ramp over pairs.ramp_steps, or over
    teacher_student.steps when 0), capped by what the buffer holds."""
    return min(ramp_gap(step, cfg.teacher_student.steps, cfg.pairs), max_gap)


# --------------------------------------------------------------------------- guard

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
            (Session 4: against the first interval's overall mean, the gap ramp alone
            refused every update after step 100 of a 225-step HDL-32E run.)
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


# --------------------------------------------------------------------------- rotation

class CheckpointRotation:
    """``adapt-<step>.pt`` files of one folder: naming, newest first, keep the last K."""

    def __init__(self, folder: str | Path, keep: int) -> None:
        self.folder, self.keep = Path(folder), keep

    def path(self, step: int) -> Path:
        return self.folder / f"{PREFIX}{step:08d}{SUFFIX}"

    @staticmethod
    def step_of(path: Path) -> int | None:
        core = path.name[len(PREFIX):-len(SUFFIX)]
        ok = path.name.startswith(PREFIX) and path.name.endswith(SUFFIX) and core.isdigit()
        return int(core) if ok else None

    def checkpoints(self) -> list[Path]:
        """Our checkpoints, newest (highest step) first."""
        if not self.folder.is_dir():
            return []
        found = [(self.step_of(p), p) for p in self.folder.iterdir() if p.is_file()]
        return [p for s, p in sorted(((s, p) for s, p in found if s is not None), reverse=True)]

    def prune(self) -> list[Path]:
        """Delete all but the newest ``keep``; returns what was deleted."""
        old = self.checkpoints()[self.keep:]
        for p in old:
            p.unlink(missing_ok=True)
        return old

    def clean_temp(self) -> list[Path]:
        """Remove temporary files of saves a kill interrupted (``.adapt-*.pt.*.tmp``)."""
        if not self.folder.is_dir():
            return []
        stale = [p for p in self.folder.glob(f".{PREFIX}*{SUFFIX}.*.tmp") if p.is_file()]
        for p in stale:
            p.unlink(missing_ok=True)
        return stale


# --------------------------------------------------------------------------- adapter

@dataclass
class IntervalOutcome:
    """What :meth:`Adapter.close_interval` did."""

    verdict: Verdict
    path: Path | None  # the checkpoint written (accepted), else None
    step: int


class Adapter:
    """Buffer + schedule + the shared teacher-student step + guard + checkpoints.

    Not thread-safe except :meth:`add_scan`: one worker calls the rest.

    Args:
        cfg: the node's config.
        device: torch device of the networks (``torch.device``).
    """

    def __init__(self, cfg: AdaptNodeConfig, device) -> None:
        a = cfg.adapt
        self.cfg, self.device, self.train_cfg = cfg, device, cfg.train_config()
        self.buffer = ScanBuffer(a.buffer_max_scans, a.buffer_max_mb, a.max_scan_interval)
        self.rotation = CheckpointRotation(a.out_dir, a.keep_last)
        self.interval: list = []  # StepStats since the last checkpoint
        self.last_stats = None
        self.last_verdict: Verdict | None = None
        self.rejections = self.checkpoints_written = self.steps_this_run = 0
        self.reference_inliers: dict[int, float] = {}  # per gap class, see judge()
        self.skipped: list[str] = []  # unreadable checkpoints passed over at start
        self._step_times: deque[float] = deque(maxlen=50)
        self.start_weights = ""  # what the run started from: a path, or "none"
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
            ref = extra.get("guard_reference")  # a float before session 4: start afresh
            self.reference_inliers = ({int(k): float(v) for k, v in ref.items()}
                                      if isinstance(ref, dict) else {})
            self.rejections = int(extra.get("rejections", 0))
            return ts, path, path, str(extra.get("start_weights", ""))
        if found:
            raise CheckpointError(f"no readable checkpoint in {self.rotation.folder} "
                                  f"({'; '.join(self.skipped)}); move them away to start anew")
        ts, self.start_weights = self._fresh()
        first = ts.save(self.rotation.path(ts.step_count), extra=self._extra())
        return ts, first, None, self.start_weights  # first: what a rejection rolls back to

    def _fresh(self):
        from integer_ros.model.checkpoint import default_checkpoint_path, resolve_checkpoint
        from integer_ros.train.step import TeacherStudentStep, build_model

        spec = self.cfg.model.checkpoint.strip()
        if spec == "default" and not default_checkpoint_path().is_file():
            raise CheckpointError(f"model.checkpoint 'default': no bundled weights at "
                                  f"{default_checkpoint_path()}; give a checkpoint path "
                                  "(or 'none' for a random start)")
        path = resolve_checkpoint(spec)
        if path is None:
            model = build_model(self.cfg.model, self.cfg.seed, self.device)
            return TeacherStudentStep.from_model(self.train_cfg, model, self.device, 0), "none"
        return (TeacherStudentStep.resume(path, self.train_cfg, self.device, total_steps=0),
                str(path))

    def _extra(self, verdict: Verdict | None = None) -> dict:
        from dataclasses import asdict

        from integer_ros.config import to_dict

        return {"role": "adapt", "adapt": to_dict(self.cfg.adapt),
                "guard_config": to_dict(self.cfg.guard),
                "guard": asdict(verdict) if verdict else {},
                "guard_reference": self.reference_inliers, "rejections": self.rejections,
                "start_weights": self.start_weights}

    # ------------------------------------------------------------------ data
    def add_scan(self, stamp_ns: int, points: np.ndarray) -> int:
        """Range-crop a raw ``(N, 3)`` scan and buffer it; returns the points kept (0: none).

        The thinning of :func:`thin_scan` waits until a pair uses the scan: a step uses
        2-3 scans while ~25 arrive at 10 Hz, and thinning them all on arrival took a third
        of a core from the training (VLP-16, this 2-core CPU).
        """
        pts = crop_scan(points, self.cfg.data.min_range, self.cfg.data.max_range)
        if len(pts):
            self.buffer.add(stamp_ns, pts, thinned=self.cfg.adapt.store_voxel_size <= 0)
        return len(pts)

    def _points(self, scan: BufferedScan) -> np.ndarray:
        """The scan as thin_scan leaves it (thinned here, once)."""
        size = self.cfg.adapt.store_voxel_size
        return self.buffer.thin(scan, lambda p: thin_cropped(p, size))

    @property
    def step(self) -> int:
        return self.ts.step_count

    def done(self) -> bool:
        return 0 < self.cfg.adapt.max_steps <= self.step

    def ready(self) -> bool:
        """Enough scans for a step (and max_steps not reached)."""
        return (not self.done() and len(self.buffer) >= self.cfg.adapt.min_scans
                and self.buffer.max_gap() >= 1)

    # ------------------------------------------------------------------ training
    def train_step(self):
        """One teacher-student step on pairs from the buffer; None when none can be formed."""
        c = self.cfg
        top = scheduled_gap(self.step, c, self.buffer.max_gap())
        rng = step_rng(c.seed, ADAPT_STREAM, self.step)
        gap = top
        if c.pairs.gap_sampling == "uniform" and top >= 1:  # as the offline PairSchedule
            gap = int(draw_gaps(rng, top, c.pairs, 1)[0])
        picks = self.buffer.pick(gap, c.pairs.batch_size, c.pairs.pair_stride, rng)
        if not picks:
            return None
        stats = self.ts.step([self._pair(s, t, gap) for s, t in picks], gap=top)
        self.interval.append(stats)
        self.last_stats = stats
        self.steps_this_run += 1
        self._step_times.append(time.monotonic())
        return stats

    def _pair(self, source: BufferedScan, target: BufferedScan, gap: int):
        """A training pair; with the motion gate on, far pairs carry their probe scan."""
        from integer_ros.train.data import ScanPair
        from integer_ros.train.motion_gate import needs_probe

        g = self.cfg.motion_gate
        probe = self.buffer.after(source, g.probe_gap) if needs_probe(gap, g) else None
        return ScanPair(self._points(source), self._points(target), gap=gap,
                        probe=None if probe is None else self._points(probe),
                        probe_gap=g.probe_gap if probe is not None else 0)

    def interval_due(self) -> bool:
        """A full interval, or a non-finite loss (no point training on from NaN weights)."""
        last = self.interval[-1].loss if self.interval else 0.0
        return len(self.interval) >= self.cfg.adapt.checkpoint_every or not np.isfinite(last)

    def close_interval(self) -> IntervalOutcome | None:
        """Guard the interval; write + rotate (accepted) or roll back (refused).

        None when no step was made since the last checkpoint.
        """
        if not self.interval:
            return None
        import torch

        finite = all(bool(torch.isfinite(p).all()) for p in self.ts.student.parameters())
        verdict = judge(self.interval, finite, self.cfg.guard, self.reference_inliers)
        interval, self.interval, self.last_verdict, path = self.interval, [], verdict, None
        if verdict.accepted:
            for b, v in inliers_by_gap(interval).items():  # gap classes seen the first time
                self.reference_inliers.setdefault(b, v)
            path = self.ts.save(self.rotation.path(self.step), extra=self._extra(verdict))
            self.accepted = path
            self.checkpoints_written += 1
            self.rotation.prune()
        else:
            self.rejections += 1
            self._roll_back()
        return IntervalOutcome(verdict, path, self.step)

    def _roll_back(self) -> None:
        """Weights, teacher and optimizer of the last accepted checkpoint; the step count
        goes on (fresh pairs and randomness)."""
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
