"""The adapt node's schema: the training sections it shares with the offline trainer,
plus ``adapt.*`` (buffer, checkpoints), ``schedule.*`` (pair gaps in seconds),
``guard.*`` (pseudo-label floors), ``probe.*`` (the pose-free score that decides what
is published) and ``node.*`` (ROS side)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from integer_ros.config import (
    QOS_CHOICES,
    DataConfig,
    FPFHConfig,
    MatchingConfig,
    ModelConfig,
    SC2PCRConfig,
    load_config,
)
from integer_ros.config import require as _check
from integer_ros.train.config import (
    ABContConfig,
    FGCConfig,
    FramesConfig,
    LogConfig,
    MDSConfig,
    MotionGateConfig,
    OptimConfig,
    PairsConfig,
    PBSAConfig,
    RegLossConfig,
    STIConfig,
    TeacherStudentConfig,
    TrainConfig,
)


@dataclass
class AdaptSection:
    """Buffer, checkpoints and resume of online adaptation (parameters ``adapt.*``)."""

    out_dir: str = "results/adapt"  # checkpoints adapt-<step>.pt, probe + scores; resume here
    resume: bool = True  # continue from the newest checkpoint in out_dir (false: it must be empty)
    checkpoint_every: int = 50  # steps per interval: guard, probe score, then maybe publish
    keep_last: int = 3  # published checkpoints kept in out_dir (older ones are deleted)
    max_steps: int = 0  # stop training at this total step count; 0 = never
    # not given: 300 scans (30 s at 10 Hz, 150 s at 2 Hz) offer every gap of the schedule
    buffer_max_scans: int = 300
    buffer_max_mb: float = 512.0  # MiB of buffered points; the oldest scans leave first
    # as frames.store_voxel_size of offline training: one point per 0.15 m cell
    store_voxel_size: float = 0.15
    # not given: a larger stamp step, or a step back (a looped bag), starts a new segment;
    # no pair spans two segments
    max_scan_interval: float = 1.0
    min_scans: int = 10  # not given: buffered scans before the first step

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
class ScheduleConfig:
    """Pair gaps in seconds of scan stamps (parameters ``schedule.*``), so that a 2 Hz and
    a 10 Hz sensor see the same motion between paired scans.

    EYOC ramps the frame gap 1 -> 30 over training (KITTI, 10 Hz: 0.1 -> 3 s). Online there
    is no end of training to ramp to: the curriculum's top gap grows by ``grow_s`` after
    every interval whose pseudo-labels are healthy and shrinks after one whose are not.
    """

    gap_min_s: float = 0.1  # KITTI's one frame; a pair is always at least one scan apart
    gap_max_s: float = 3.0  # KITTI's 30 frames at 10 Hz
    start_s: float = 0.5  # not given: the top gap of the first interval
    grow_s: float = 0.5  # not given: the top gap's growth after a healthy interval
    shrink: float = 0.5  # not given: (top - gap_min) is scaled by this after an unhealthy one
    # not given: an interval is healthy when its labelled share and its mean teacher
    # inliers (|C+| of the labelling pass, of fgc.num_samples) are both at least these
    healthy_labelled: float = 0.8
    healthy_inliers: float = 100.0

    def __post_init__(self) -> None:
        _check(0 < self.gap_min_s <= self.gap_max_s,
               "schedule: need 0 < gap_min_s <= gap_max_s")
        _check(self.grow_s >= 0 and 0 <= self.shrink <= 1,
               "schedule: need grow_s >= 0 and 0 <= shrink <= 1")
        _check(0 <= self.healthy_labelled <= 1 and self.healthy_inliers >= 0,
               "schedule: need 0 <= healthy_labelled <= 1 and healthy_inliers >= 0")


@dataclass
class GuardConfig:
    """When an interval's update is refused on its pseudo-labels (parameters ``guard.*``)."""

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
class ProbeConfig:
    """The pose-free score of every candidate checkpoint (parameters ``probe.*``).

    ``pairs`` buffered scan pairs, spread in time gap from schedule.gap_min_s to
    schedule.gap_max_s, are fixed once the buffer spans the schedule; each gets a
    reference pose from FPFH + SC2-PCR (+ point-to-plane ICP), computed once. A candidate's
    score = share of pairs whose pose agrees with the reference + ``inlier_weight`` x the
    mean inlier ratio of its feature matches under the reference pose (within
    sc2pcr.inlier_threshold): the first counts registrations, the second measures the
    features continuously, and neither depends on the network's own pose.
    It is published only when it beats the best score by ``margin``; a score below
    best + ``rollback_below`` rolls training back to the best. 0 pairs: no probe, every
    interval the guard accepts is published.
    """

    pairs: int = 8  # not given: 16 scans described per interval (~10 % of a 2-core budget)
    agree_trans_m: float = 0.6  # not given: 2 x data.voxel_size
    agree_rot_deg: float = 3.0  # not given
    inlier_weight: float = 1.0  # not given: one more agreeing pair of 8 = +0.125 inlier ratio
    margin: float = 0.01  # not given: the published score climbs by at least this
    rollback_below: float = 0.0  # not given: candidate < best + this -> back to the best
    reference_icp: bool = True  # refine the FPFH + SC2-PCR reference with ICP
    # the FPFH reference must hold this many SC2-PCR inliers, else the pair is not a probe
    min_reference_inliers: int = 50
    min_span_s: float = 0.0  # probe chosen once a segment spans this; 0: schedule.gap_max_s
    # not given: SC2-PCR's cost grows with the square of the matches; 2500 per scan keeps a
    # probe pair near a second where matching.num_samples (5000) takes ~4x that
    num_samples: int = 2500
    fpfh: FPFHConfig = field(default_factory=FPFHConfig)

    def __post_init__(self) -> None:
        _check(self.pairs >= 0 and self.agree_trans_m > 0 and self.agree_rot_deg > 0,
               "probe: need pairs >= 0, agree_trans_m > 0 and agree_rot_deg > 0")
        _check(self.inlier_weight >= 0 and self.margin >= 0 and self.min_span_s >= 0,
               "probe: need inlier_weight, margin and min_span_s >= 0")
        _check(self.num_samples >= 3, "probe.num_samples must be >= 3")


@dataclass
class AdaptNodeSection:
    """The adapt node's ROS-side behaviour (parameters ``node.*``)."""

    qos: str = "sensor_data"  # input QoS: "sensor_data" (best effort, depth 5) | "reliable"
    reliable_depth: int = 100  # history depth of the reliable input profile
    weights_topic: str = "integer_ros/weights"  # published (best) checkpoints, relative; "" off
    diagnostics_period: float = 1.0  # s

    def __post_init__(self) -> None:
        _check(self.qos in QOS_CHOICES, f"node.qos '{self.qos}': use one of "
               f"{', '.join(QOS_CHOICES)}")
        _check(self.reliable_depth >= 1, "node.reliable_depth must be >= 1")
        _check(self.diagnostics_period > 0, "node.diagnostics_period must be > 0")


@dataclass
class AdaptNodeConfig:
    """Everything the adapt node reads: the training sections it uses, then adapt,
    schedule, guard, probe, node.

    The training sections are the offline trainer's classes (integer_ros/train/config.py)
    with their defaults. Online: the lr is constant (``optim.final_lr_ratio`` unused), the
    student starts as the loaded weights (``teacher_student.student_init`` unused), and
    the pair gaps come from ``schedule.*`` in seconds (``pairs.gap_min``, ``gap_max``,
    ``pair_stride``, ``ramp_steps`` and ``teacher_student.steps`` unused).
    """

    seed: int = 0  # pair picks and every step's sampling are functions of (seed, step)
    deterministic: bool = True  # torch deterministic algorithms (as offline training)
    data: DataConfig = field(default_factory=DataConfig)
    # "default": the bundled weights; "none": a seeded random start; or a checkpoint path
    model: ModelConfig = field(default_factory=ModelConfig)
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    sc2pcr: SC2PCRConfig = field(default_factory=SC2PCRConfig)
    pairs: PairsConfig = field(default_factory=lambda: PairsConfig(gap_sampling="uniform"))
    # lr 3e-4, not the offline 1e-3: from trained weights, 1e-3 rolled back every interval
    # on the real wide-FOV scans of docs/ADAPTATION.md (half the probe score in 20 steps)
    teacher_student: TeacherStudentConfig = field(default_factory=lambda: TeacherStudentConfig(
        optim=OptimConfig(lr=3e-4)))
    loss: RegLossConfig = field(default_factory=RegLossConfig)
    fgc: FGCConfig = field(default_factory=FGCConfig)
    pbsa: PBSAConfig = field(default_factory=PBSAConfig)
    abcont: ABContConfig = field(default_factory=ABContConfig)
    mds: MDSConfig = field(default_factory=MDSConfig)
    motion_gate: MotionGateConfig = field(default_factory=lambda: MotionGateConfig(enabled=True))
    adapt: AdaptSection = field(default_factory=AdaptSection)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    guard: GuardConfig = field(default_factory=GuardConfig)
    probe: ProbeConfig = field(default_factory=ProbeConfig)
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
