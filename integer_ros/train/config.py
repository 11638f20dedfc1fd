"""Training configuration: the schema of ``integer-ros train`` and of the adapt node.

Built with the project's one config machinery (:func:`integer_ros.config.from_dict` /
:func:`~integer_ros.config.load_config`): nested YAML, ``--set pbsa.steps=2`` overrides,
unknown keys and wrong types are a :class:`~integer_ros.errors.ConfigError`.  The
registration sections (``data``, ``model``, ``matching``, ``sc2pcr``) are the very classes
the Registrator reads, so a trained checkpoint carries the settings it was trained with.

METHOD.md gives some values; every other one is a choice made here and says so
(``not given:``) with the reason.  Each INTEGER component has an ``enabled`` switch so the
paper's ablations (w/o STI / PBSA / FGC / ABCont / MDS) are config changes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from integer_ros.config import DataConfig, MatchingConfig, ModelConfig, SC2PCRConfig, load_config
from integer_ros.config import require as _check

OPTIMIZERS = ("sgd", "adam")
STUDENT_INITS = ("teacher", "random")




@dataclass
class FramesConfig:
    """Where training scans come from and how they are cached."""

    # KITTI-format sequence folders (velodyne/*.bin, optional poses.txt) or rosbag2/MCAP
    # bags; each is decoded once into the frame store below.
    sources: tuple[str, ...] = ()
    cache_dir: str = "data/cache/frames"  # one store per source, reused (data/ is ignored)
    # not given: the store keeps one point per 0.15 m cell (half the network voxel), so
    # crops, rotations and sparse views still see sub-voxel positions, at ~1/2 the size
    # of a raw KITTI scan.
    store_voxel_size: float = 0.15
    points_topic: str = "/points"  # bag sources
    pose_topic: str = "/gt/pose"  # bag sources: read for metrics only
    frame_stride: int = 1  # keep every N-th scan of a source
    max_frames: int = 0  # per source; 0 = all

    def __post_init__(self) -> None:
        _check(self.store_voxel_size >= 0, "frames.store_voxel_size must be >= 0")
        _check(self.frame_stride >= 1 and self.max_frames >= 0,
               "frames.frame_stride must be >= 1 and frames.max_frames >= 0")


@dataclass
class PairsConfig:
    """EYOC's progressive schedule of real scan pairs (stage 2)."""

    pair_stride: int = 11  # EYOC: a pair starts every 11 frames
    gap_min: int = 1  # EYOC: the frame gap grows linearly from 1 ...
    gap_max: int = 30  # ... to 30 over training
    batch_size: int = 1  # not given: pairs per step; 1 fits the 2-core CPU (EYOC/FCGF: 2-8)
    # "fixed": every pair of a step has the scheduled gap (EYOC's schedule read literally);
    # "uniform": the gap is drawn from [gap_min, scheduled gap], so the short gaps the
    # teacher labels well keep being trained while the range grows.
    gap_sampling: str = "fixed"
    # Steps over which the gap grows to gap_max, then stays; 0 = the whole stage (EYOC).
    # A stage 2 resumed from a student that already ran the ramp sets it short.
    ramp_steps: int = 0

    def __post_init__(self) -> None:
        _check(self.pair_stride >= 1, "pairs.pair_stride must be >= 1")
        _check(self.ramp_steps >= 0, "pairs.ramp_steps must be >= 0")
        _check(self.gap_sampling in ("fixed", "uniform"),
               "pairs.gap_sampling must be 'fixed' or 'uniform'")
        _check(1 <= self.gap_min <= self.gap_max, "pairs: need 1 <= gap_min <= gap_max")
        _check(self.batch_size >= 1, "pairs.batch_size must be >= 1")


@dataclass
class OptimConfig:
    """Optimizer and learning-rate schedule of one stage."""

    name: str = "adam"  # not given: Adam converges within the few thousand CPU steps; FCGF: SGD
    lr: float = 1e-3  # not given: Adam's usual rate for BN networks
    final_lr_ratio: float = 0.1  # exponential decay to lr * ratio at the last step (FCGF decays)
    momentum: float = 0.8  # SGD only (FCGF's value)
    weight_decay: float = 1e-4  # FCGF
    grad_clip: float = 10.0  # not given: guards against a rare exploding pseudo-label batch; 0 off

    def __post_init__(self) -> None:
        _check(self.name in OPTIMIZERS, f"optim.name '{self.name}': use one of "
               f"{', '.join(OPTIMIZERS)}")
        _check(self.lr > 0 and 0 < self.final_lr_ratio <= 1, "optim: need lr > 0, "
               "0 < final_lr_ratio <= 1")
        _check(self.weight_decay >= 0 and self.grad_clip >= 0,
               "optim.weight_decay/grad_clip must be >= 0")


@dataclass
class STIConfig:
    """Stage 1: synthetic teacher initialisation from single scans (no poses)."""

    enabled: bool = True  # off: the teacher starts from random weights (ablation w/o STI)
    steps: int = 2000
    # wall-clock cap of the stage (s; 0: none): it ends early, checkpointed, so a run
    # sized for a machine whose speed is unknown still fits its slot (scripts/train_gpu.sh)
    max_seconds: float = 0.0
    batch_size: int = 1  # not given: scans per step (each gives one fragment pair)
    optim: OptimConfig = field(default_factory=OptimConfig)
    # Crops: two slabs of the scan along a random horizontal direction sharing a fraction
    # `overlap` of the points. Not given: 0.3-0.9 spans KITTI pairs 5-40 m apart.
    overlap_min: float = 0.3
    overlap_max: float = 0.9
    # Rigid motion of the second fragment. Not given: any heading (turns, loops), the
    # small roll/pitch of a car, and a translation as large as a 10 m pair.
    max_yaw_deg: float = 180.0
    max_tilt_deg: float = 3.0
    max_translation: float = 10.0  # horizontal, m
    max_z_translation: float = 0.5  # m
    # Periodic sampling, keep iff cos(2 pi d / period) > cos(pi prop). Not given: bands of
    # 1.5-6 m around a centre up to 30 m from the sensor mimic the ring spacing of a
    # 64-beam LiDAR at 10-40 m; prop keeps 50-90 % of each band.
    period_min: float = 1.5
    period_max: float = 6.0
    prop_min: float = 0.5
    prop_max: float = 0.9
    centre_radius: float = 30.0
    jitter: float = 0.01  # m, Gaussian noise per point (LiDAR range noise ~1-2 cm)

    def __post_init__(self) -> None:
        _check(self.steps >= 0 and self.batch_size >= 1, "sti: need steps >= 0, batch_size >= 1")
        _check(self.max_seconds >= 0, "sti.max_seconds must be >= 0")
        _check(0 < self.overlap_min <= self.overlap_max <= 1, "sti: need 0 < overlap_min "
               "<= overlap_max <= 1")
        _check(0 < self.period_min <= self.period_max, "sti: need 0 < period_min <= period_max")
        _check(0 < self.prop_min <= self.prop_max <= 1, "sti: need 0 < prop_min <= prop_max <= 1")
        _check(min(self.max_yaw_deg, self.max_tilt_deg, self.max_translation,
                   self.max_z_translation, self.centre_radius, self.jitter) >= 0,
               "sti: ranges must be >= 0")


@dataclass
class RegLossConfig:
    """L_reg, FCGF's hardest-contrastive loss (METHOD.md values)."""

    num_pos: int = 1024  # positives per pair
    num_hn: int = 256  # random pool per cloud for the hardest negative
    pos_margin: float = 0.1  # on the squared distance
    neg_margin: float = 1.4
    pos_radius_voxels: float = 1.5  # known transforms: target points within 1.5 voxel

    def __post_init__(self) -> None:
        _check(self.num_pos >= 1 and self.num_hn >= 1, "loss.num_pos/num_hn must be >= 1")
        _check(self.pos_radius_voxels > 0, "loss.pos_radius_voxels must be > 0")


@dataclass
class TeacherStudentConfig:
    """Stage 2: teacher-student training on real consecutive pairs."""

    steps: int = 4000
    max_seconds: float = 0.0  # wall-clock cap of the stage (s; 0: none), as sti.max_seconds
    optim: OptimConfig = field(default_factory=OptimConfig)
    ema_momentum: float = 0.99  # not given: teacher time constant ~100 steps
    # not given: the student starts as a copy of the STI teacher ("teacher"); "random"
    # starts it from scratch, and with EMA the teacher then forgets STI within ~100 steps.
    student_init: str = "teacher"

    def __post_init__(self) -> None:
        _check(self.steps >= 0 and self.max_seconds >= 0,
               "teacher_student: need steps >= 0, max_seconds >= 0")
        _check(0 <= self.ema_momentum < 1, "teacher_student.ema_momentum must be in [0, 1)")
        _check(self.student_init in STUDENT_INITS, f"teacher_student.student_init "
               f"'{self.student_init}': use one of {', '.join(STUDENT_INITS)}")


@dataclass
class RotationConfig:
    """Rotation augmentation (train/turn.py; not in the paper): each scan of a pair turned
    on its own, the labels' pose following as ``R_t T R_s^-1``.

    Consecutive real pairs rarely turn by more than a few degrees, so a student trained on
    them alone fails on the 40-90 deg turns of far pairs, hand-held sensors and loop
    closures, where rotation-invariant FPFH wins.  Not given: the full circle of yaw and
    the few degrees of roll/pitch of a car or a hand-held sensor.  Off (0, 0): stage 1 and
    stage 2 are bit-identical to a run without this section.
    """

    yaw_deg: float = 0.0  # yaw drawn from [-yaw_deg, yaw_deg] per scan; 180: full circle
    tilt_deg: float = 0.0  # tilt about a random horizontal axis, drawn from [0, tilt_deg]
    fraction: float = 1.0  # share of pairs turned; the rest stay as the sensor saw them
    sti: bool = True  # turn the fragments of stage 1
    teacher_student: bool = True  # turn the student's scans of stage 2

    def __post_init__(self) -> None:
        _check(0 <= self.yaw_deg <= 180, "rotation.yaw_deg must be in [0, 180]")
        _check(0 <= self.tilt_deg <= 30, "rotation.tilt_deg must be in [0, 30]")
        _check(0 < self.fraction <= 1, "rotation.fraction must be in (0, 1]")


@dataclass
class DistillConfig:
    """``integer-ros distill`` (train/distill.py; not in the paper): a narrower student
    learns the descriptors of a trained one, without poses.

    Each step takes two scans of one source up to ``max_gap`` frames apart, turns both by
    one random yaw (the teacher sees the same input, so no label has to move), and scores
    the student on the teacher's voxels.  Not given: the temperature makes the softmax
    over 4096 target samples pick the teacher's nearest one; 1024 source rows cost
    ~10 ms a step.
    """

    teacher: str = "default"  # checkpoint whose descriptors are learned ("default": shipped)
    steps: int = 4000
    max_seconds: float = 0.0  # wall-clock cap (s; 0: none)
    optim: OptimConfig = field(default_factory=lambda: OptimConfig(lr=2e-3, final_lr_ratio=0.01))
    max_gap: int = 10  # frames between the two scans of a step's pair, drawn from [0, max_gap]
    yaw_deg: float = 180.0  # both scans turned by one yaw from [-yaw_deg, yaw_deg]
    feature_weight: float = 1.0  # 1 - cos(student, teacher) per voxel, both scans
    relation_weight: float = 1.0  # KL of the teacher's and the student's matching softmax
    temperature: float = 0.05  # of the matching softmax (descriptors have unit norm)
    source_samples: int = 1024  # source voxels whose matching distribution is learned
    target_samples: int = 4096  # target voxels it is taken over
    # > 0: the student sees each scan turned by its own further yaw from
    # [-student_turn_deg, student_turn_deg] (voxelised again), the teacher sees it as drawn;
    # each student voxel learns the teacher's descriptor of the voxel its point lies in, and
    # the matching term compares a pair the student sees turned apart with the teacher's
    # upright one: one description for every heading. 0: both see the same voxels
    student_turn_deg: float = 0.0
    # > 0: the student's voxel edge (m), other than the teacher's data.voxel_size; each
    # student voxel learns the teacher's descriptor of the voxel its first point lies in,
    # and the checkpoint records this edge as its voxel size. 0: the teacher's
    student_voxel_size: float = 0.0
    # checkpoint the student starts from (its widths must be model.channels/tr_channels);
    # "": fresh weights of model.seed
    init: str = ""

    def __post_init__(self) -> None:
        _check(self.steps >= 0 and self.max_seconds >= 0,
               "distill: need steps >= 0, max_seconds >= 0")
        _check(0 <= self.student_turn_deg <= 180, "distill.student_turn_deg must be in [0, 180]")
        _check(self.student_voxel_size >= 0, "distill.student_voxel_size must be >= 0")
        _check(self.max_gap >= 0, "distill.max_gap must be >= 0")
        _check(0 <= self.yaw_deg <= 180, "distill.yaw_deg must be in [0, 180]")
        _check(self.feature_weight >= 0 and self.relation_weight >= 0
               and self.feature_weight + self.relation_weight > 0,
               "distill: weights must be >= 0, not both 0")
        _check(self.temperature > 0, "distill.temperature must be > 0")
        _check(self.source_samples >= 1 and self.target_samples >= 1,
               "distill.source_samples/target_samples must be >= 1")


@dataclass
class FGCConfig:
    """Feature-Geometry Clustering, Algorithm 1 (pseudo-label mining)."""

    # off (ablation w/o FGC): one SC2-PCR on all teacher matches, labels by NN under its
    # pose (EYOC's labelling).
    enabled: bool = True
    # not given: keypoints sampled per cloud for FGC; SC2-PCR costs O(N^2) per iteration,
    # and 5000 (the test protocol) would dominate a CPU step.
    num_samples: int = 2000
    seed_threshold: float = 0.8  # not given: cosine of matched unit features for seeds C0
    min_seeds: int = 64  # not given: too few seeds -> take the best matches instead
    # not given: at most half the matches seed C0, so the loop always has matches to mine
    seed_max_ratio: float = 0.5
    top_ratio: float = 0.4  # paper: add the top 0.4 * |C_U| by S+
    max_iters: int = 100  # paper
    cos_guard: float = 0.05  # |a| or |f| below this: no direction, D_C := 1 (A+ ~ 0)
    num_labels: int = 1024  # paper: n_c
    # not given: a wrong pose on 2000 random matches still gathers ~15-25 accidental
    # inliers (measured on simulated KITTI); below this the pair gives no labels at all.
    min_inliers: int = 30
    label_radius: float = 2.0  # EYOC: NN pairs under T kept within 2 m

    def __post_init__(self) -> None:
        _check(self.num_samples >= 16, "fgc.num_samples must be >= 16")
        _check(-1 <= self.seed_threshold <= 1, "fgc.seed_threshold is a cosine in [-1, 1]")
        _check(self.min_seeds >= 3 and self.min_inliers >= 3,
               "fgc.min_seeds and fgc.min_inliers must be >= 3")
        _check(0 < self.seed_max_ratio <= 1, "fgc.seed_max_ratio must be in (0, 1]")
        _check(0 < self.top_ratio <= 1 and self.max_iters >= 0,
               "fgc: need 0 < top_ratio <= 1, max_iters >= 0")
        _check(self.num_labels >= 1 and self.label_radius > 0 and self.cos_guard > 0,
               "fgc.num_labels/label_radius/cos_guard must be > 0")


@dataclass
class PBSAConfig:
    """Per-Batch Self-Adaption: a transient, batch-specific copy phi of the teacher."""

    enabled: bool = True  # off (ablation w/o PBSA): pass 2 uses the teacher itself
    steps: int = 1  # paper: "an InfoNCE step"
    # not given: Adam's first step moves every weight by ~lr; 1e-3 (~3 % of a weight)
    # raised |C+| on most pairs tried here, 1e-2 broke good teachers
    lr: float = 1e-3
    temperature: float = 0.07  # PointContrast's value (on distances, see losses.py)
    num_pos: int = 256  # not given: inliers C+ sampled as positives
    max_hard: int = 512  # not given: hard samples used (closest to A+ first)

    def __post_init__(self) -> None:
        _check(self.steps >= 0 and self.lr > 0 and self.temperature > 0,
               "pbsa: need steps >= 0, lr > 0, temperature > 0")
        _check(self.num_pos >= 1 and self.max_hard >= 1, "pbsa.num_pos/max_hard must be >= 1")


@dataclass
class ABContConfig:
    """Anchor-Based Contrastive learning: L = L_reg + lambda_corr * L_corr."""

    enabled: bool = True  # off (ablation w/o ABCont): L = L_reg
    lambda_corr: float = 0.5  # not given: keeps L_corr (~log n_n at start) below L_reg's scale
    num_pos: int = 256  # not given: n_p
    num_neg: int = 1024  # not given: n_n
    temperature: float = 0.07  # PointContrast's value (on distances, see losses.py)
    inlier_threshold: float = 0.6  # student matches within this under the teacher pose: C+

    def __post_init__(self) -> None:
        _check(self.lambda_corr >= 0 and self.temperature > 0 and self.inlier_threshold > 0,
               "abcont: need lambda_corr >= 0, temperature > 0, inlier_threshold > 0")
        _check(self.num_pos >= 1 and self.num_neg >= 1, "abcont.num_pos/num_neg must be >= 1")


@dataclass
class MDSConfig:
    """Mixed-Density Student: a sparse view P-, Q- of every pair."""

    enabled: bool = True  # off (ablation w/o MDS): dense view only
    # not given: 0.6 m (2 x the network voxel) leaves ~1/4 of the dense points, between an
    # HDL-32E's and a VLP-16's density relative to the HDL-64E.
    voxel_size: float = 0.6
    lambda_sparse: float = 0.5  # not given (lambda_1): the dense view (inference) dominates

    def __post_init__(self) -> None:
        _check(self.voxel_size > 0 and self.lambda_sparse >= 0,
               "mds: need voxel_size > 0, lambda_sparse >= 0")


@dataclass
class MotionGateConfig:
    """Label-free check of a far pair's pseudo-label pose against the teacher's own motion.

    Not in the paper.  Far pairs that the teacher cannot register collapse onto a
    near-identity pose (sensor-fixed structure such as ground rings agrees with it), with as
    many SC2-PCR inliers as true poses (in a stage-2 run without the gate: median 72 inliers
    on wrong poses, 109 on right ones), and training on them collapsed stage 2.  The gate
    registers a short probe pair (source, source + probe_gap) with the teacher, whose short
    gaps are reliable, extrapolates its translation at constant speed to the pair's gap and
    refuses the far pose (no labels, no PBSA samples) when its translation length disagrees.
    No ground truth is read: the probe is the teacher's own estimate.
    """

    enabled: bool = False
    probe_gap: int = 2  # frames; the teacher's tIR is ~0.85 at gaps 1-2
    min_gap: int = 4  # pairs up to this gap are trusted as they are (no probe)
    tol_abs: float = 2.0  # m allowed between |t| and the extrapolated length ...
    tol_rel: float = 0.4  # ... plus this share of it (speed changes within ~3 s of driving)

    def __post_init__(self) -> None:
        _check(self.probe_gap >= 1 and self.min_gap >= self.probe_gap,
               "motion_gate: need 1 <= probe_gap <= min_gap")
        _check(self.tol_abs >= 0 and self.tol_rel >= 0, "motion_gate: tolerances must be >= 0")


@dataclass
class LogConfig:
    """Progress, logs, curves and checkpoints."""

    progress: bool = True  # tqdm bars
    checkpoint_every: int = 100  # steps; also at the end of each stage
    plot_every: int = 100  # steps; PNG curves
    tir_threshold: float = 0.6  # m: a pseudo-label is a true inlier within this (metrics only)
    # stage 2: keep a copy of the student every this many steps (snapshots/), so weights can
    # be picked on validation bags after the run; 0 keeps none.
    snapshot_every: int = 0

    def __post_init__(self) -> None:
        _check(self.checkpoint_every >= 1 and self.plot_every >= 1,
               "log.checkpoint_every/plot_every must be >= 1")
        _check(self.snapshot_every >= 0, "log.snapshot_every must be >= 0")


@dataclass
class TrainConfig:
    """Everything `integer-ros train` and the adapt node read."""

    seed: int = 0
    # torch.use_deterministic_algorithms: without it, multi-threaded CPU backward passes
    # differ in the last bits from run to run and a resumed run drifts from the original
    # (no measurable cost on a 2-core CPU).  On CUDA, ops without a deterministic kernel warn.
    deterministic: bool = True
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=lambda: ModelConfig(checkpoint="none"))
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    sc2pcr: SC2PCRConfig = field(default_factory=SC2PCRConfig)
    frames: FramesConfig = field(default_factory=FramesConfig)
    pairs: PairsConfig = field(default_factory=PairsConfig)
    sti: STIConfig = field(default_factory=STIConfig)
    teacher_student: TeacherStudentConfig = field(default_factory=TeacherStudentConfig)
    rotation: RotationConfig = field(default_factory=RotationConfig)
    distill: DistillConfig = field(default_factory=DistillConfig)
    loss: RegLossConfig = field(default_factory=RegLossConfig)
    fgc: FGCConfig = field(default_factory=FGCConfig)
    pbsa: PBSAConfig = field(default_factory=PBSAConfig)
    abcont: ABContConfig = field(default_factory=ABContConfig)
    mds: MDSConfig = field(default_factory=MDSConfig)
    motion_gate: MotionGateConfig = field(default_factory=MotionGateConfig)
    log: LogConfig = field(default_factory=LogConfig)


def load_train_config(path: str | Path | None = None,
                      overrides: list[str] | None = None) -> TrainConfig:
    """Defaults <- YAML ``path`` <- ``key=value`` overrides, validated."""
    return load_config(TrainConfig, path, overrides)
