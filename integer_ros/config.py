"""The one configuration schema of integer_ros.

Every knob lives in a dataclass below.  The same objects are built from
YAML files in ``config/`` (plain nested mappings, or the ROS form
``node_name: {ros__parameters: {...}}``), from command-line overrides
(``--set sc2pcr.inlier_threshold=0.5``) and from ROS parameters, whose names
are the dotted paths of the nested keys (``sc2pcr.inlier_threshold``).

Unknown keys and values of the wrong type are a :class:`ConfigError`.  Values the
paper does not give are chosen here; each says so in its comment.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, TypeVar

from integer_ros.errors import ConfigError

T = TypeVar("T")


@dataclass
class DataConfig:
    """Scan preprocessing shared by every method."""

    voxel_size: float = 0.3  # FCGF/EYOC KITTI voxel (m)
    min_range: float = 2.0  # not given: drops returns off the ego vehicle (m)
    max_range: float = 100.0  # not given: beyond KITTI's useful range (m)
    max_points: int = 400_000  # cap: larger clouds are randomly thinned, not refused
    # not in the paper (registration/deskew.py): undo the motion during a sweep with a
    # constant velocity (the register node's last twist) and the per-point times drivers
    # send (Velodyne `time`, Ouster `t`, Hesai `timestamp`). Off: the paper's scans are
    # KITTI's, already motion-compensated.
    deskew: bool = False
    # not in the paper (registration/level.py): the network describes each scan
    # levelled, its up direction (from its horizontal surfaces) turned onto +z, so a
    # sensor that tilts (hand-held, a robot or car that pitches and rolls) describes the
    # scene as an upright one does; poses and keypoints stay in the scan's frame, the FPFH
    # path is unaffected (rotation invariant). Validation: docs/RESULTS.md#levelled-scans.
    # false: the scan as the sensor gave it (the paper's)
    level: bool = True


@dataclass
class WeightsConfig:
    """Where the student's weights come from and where they run (node, CLI, evaluation).

    The architecture is not configured here: it comes from the checkpoint, which records
    the widths that built it (:func:`integer_ros.model.checkpoint.model_from_checkpoint`).
    """

    # "default": the bundled weights; "narrow": the bundled distilled student (faster);
    # "tiny": a student distilled to a quarter of the parameters; "coarse", "coarse50": the
    # tiny widths distilled onto 0.4 and 0.5 m voxels (coarse50 is the register node's;
    # set data.voxel_size to the weights' edge);
    # "turned": the narrow student that describes a scan alike at any heading (sensors that
    # turn: hand-held, small robots; it loses far car pairs, docs/RESULTS.md); "turned50":
    # coarse50 taught the same, at coarse50's speed (data.voxel_size 0.5); "mix": the
    # default's network fine-tuned on a mix of sensors with half the pairs turned;
    # "allround": the same fine-tune with a quarter of the pairs turned (docs/TRAINING.md);
    # "allround50": allround distilled onto coarse50's widths and 0.5 m voxels;
    # "" or "none": no weights (learned -> FPFH fallback); otherwise a path to a checkpoint
    # written by `integer-ros train` or `integer-ros distill`.
    checkpoint: str = "default"
    device: str = "cpu"  # "cpu", "cuda", "cuda:N" or "auto" (cuda when present)
    num_threads: int = 0  # torch intra-op threads; 0 leaves torch's default
    # register() of two raw scans at one torch thread (num_threads: 1, the register
    # node's) on the CPU: the target is described on a second thread while the source
    # is, one core each (pairs ~1.3x faster on 2 cores, docs/RESULTS.md); false: in turn
    parallel_pair: bool = True


@dataclass
class ModelConfig(WeightsConfig):
    """Training and adaptation: the weights to start from, plus the backbone (FCGF
    ResUNetBN2C) that a fresh model (``checkpoint: none``) is built with. A run that starts
    from a checkpoint takes the checkpoint's recorded widths. Saved in every checkpoint as
    its ``model_config``."""

    in_channels: int = 1  # occupancy (ones), as FCGF on KITTI
    out_channels: int = 32
    channels: tuple[int, ...] = (32, 64, 128, 256)  # encoder widths, FCGF
    tr_channels: tuple[int, ...] = (64, 64, 64, 128)  # decoder widths, FCGF
    conv1_kernel_size: int = 5
    bn_momentum: float = 0.05


@dataclass
class MatchingConfig:
    """Feature matching between sampled points of the two scans."""

    num_samples: int = 5000  # points sampled per cloud (SC2-PCR KITTI protocol)
    mode: str = "one_way"  # "one_way" | "mutual" | "topk"
    topk: int = 2  # candidates per source point in "topk" mode


@dataclass
class SC2PCRConfig:
    """SC2-PCR robust estimator (METHOD.md, KITTI defaults)."""

    d_thr: float = 0.6  # paper: 2 x voxel; the official KITTI config uses 0.1 with nms 0.6
    nms_radius: float = 0.6
    seed_ratio: float = 0.2
    k1: int = 30
    k2: int = 20
    power_iters: int = 20
    # not given: power iteration stops once no entry of the unit vector moves by more
    # than power_tol * max entry (the official code stops on allclose); 0 = always 20
    power_tol: float = 1e-4
    inlier_threshold: float = 0.6
    refine_threshold: float = 1.2
    refine_iters: int = 20
    max_correspondences: int = 8000


@dataclass
class FPFHConfig:
    """Classical features (FPFH) for the fallback and baseline paths."""

    voxel_size: float = 0.3  # not given: same grid as the learned path
    normal_radius: float = 1.0  # not given: ~3 voxels, enough neighbours on LiDAR rings
    normal_max_nn: int = 30
    feature_radius: float = 2.5  # not given: ~8 voxels, the usual 5-10x voxel rule
    feature_max_nn: int = 100


@dataclass
class RansacConfig:
    """Open3D feature RANSAC (reference baseline only)."""

    distance_threshold: float = 0.6
    max_iterations: int = 100_000
    confidence: float = 0.999
    ransac_n: int = 3
    mutual_filter: bool = False


@dataclass
class RegistrationConfig:
    """What the :class:`~integer_ros.registration.registrator.Registrator` does and when it converged."""

    # "auto" | "learned" | "fpfh" | "fpfh-ransac". auto (auto.py): the learned path, and
    # FPFH + SC2-PCR too when its result is weak; at or above both on every validation
    # set (docs/RESULTS.md, "auto")
    method: str = "auto"
    min_inliers: int = 50  # not given: below this a result is flagged not converged
    min_inlier_ratio: float = 0.0
    # not given: a scan whose normals leave a direction unconstrained (plane, corridor;
    # lambda_min/lambda_max of mean(n n^T) below this, see degeneracy.py) never converges
    min_constraint_ratio: float = 0.01
    icp_refine: bool = False  # the paper's protocol has no ICP
    icp_threshold: float = 0.6
    seed: int = 0  # sampling seed: results are deterministic for a seed
    # not in the paper (yaw_priors.py): source turns (deg) tried when a learned result
    # overlaps less above-ground structure than yaw_retry_below_overlap (overlap.py); each
    # costs one more backbone pass. Empty: off (consecutive scans at 10 Hz turn little).
    yaw_priors_deg: tuple[float, ...] = ()
    yaw_retry_below_overlap: float = 0.5  # val sim 07: right poses 0.35-0.88, wrong <= 0.28
    yaw_switch_margin: float = 0.05  # a turned result needs this much more overlap
    overlap_height: float = 0.7  # m above the ground level that counts as structure
    # not in the paper: SC2-PCR runner-up poses (>2 m or >5 deg from the chosen one) also
    # scored by overlap on a retried pair; one replaces its attempt's pose with
    # yaw_switch_margin more overlap. A translation slide along a street keeps many
    # inliers but little above-ground overlap. 0: off. Needs the overlap check, which runs
    # when yaw_priors_deg is set or this is > 0; only a weak result refines and scores
    # them. 64, chosen on validation sim06 + sim07 (354 pairs, one description per scan)
    # among 0 / 3 / 6 / 10 / 20 / 32 / 64: learned mRR 72.0 / 77.2 / 80.1 / 82.2 / 84.3 /
    # 85.1 / 85.4, auto 79.9 / 84.2 / 86.8 / 88.7 / 90.0 / 90.3 / 90.3 (docs/RESULTS.md,
    # "Runner-up poses")
    pose_alternatives: int = 64
    # method "auto" (registration/auto.py): a learned result is weak, and FPFH + SC2-PCR
    # runs too, when its scene does not constrain the pose (min_constraint_ratio), it has
    # fewer inliers than auto_min_inliers or it overlaps less above-ground structure than
    # auto_min_overlap. Not given: a wrong pose still finds 30-80 inliers on road
    # structure (yaw_priors.py), so the overlap judges: right HDL-64 poses overlap
    # 0.35-0.88 on val sim 07, wrong ones at most 0.28; on the real wide-FOV scans of the
    # shared data, against references through their consecutive scans, the shipped
    # weights' wrong poses (with their 64 runner-up poses) overlap below 0.55 but one
    # (0.657, 56 inliers of the CLI's 5000 samples, below the bar of 100): every wrong one is
    # weak and auto is at or above FPFH + SC2-PCR at every time gap (docs/RESULTS.md,
    # "The choice in clutter").
    auto_min_inliers: int = 100
    auto_min_overlap: float = 0.55
    auto_switch_margin: float = 0.02  # FPFH's pose needs this much more overlap to win
    # the choice between the two poses of a weak pair: the above-ground overlap of the
    # scans' points at this voxel (m), within this distance, or at 0 the keypoint overlap
    # above. 0 on the command line: with its 64 runner-up poses the keypoints choose as
    # the points do on every simulated validation set and keep one more right FPFH pose
    # of the real wide-FOV scans (mRR 94.7 against 93.0; docs/RESULTS.md, "The choice in
    # clutter"); the node's coarse learned path chooses by the points at 0.15 m
    auto_score_voxel: float = 0.0
    # and FPFH's pose must overlap more by the keypoints too (at all): far car pairs, whose
    # right learned poses overlap the points little, keep them where a wrong FPFH pose lands
    # more points but fewer keypoints (docs/RESULTS.md, "The choice in clutter")
    auto_confirm_keypoints: bool = True


@dataclass
class RegistratorConfig:
    """Everything needed to register two scans."""

    data: DataConfig = field(default_factory=DataConfig)
    model: WeightsConfig = field(default_factory=WeightsConfig)
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    sc2pcr: SC2PCRConfig = field(default_factory=SC2PCRConfig)
    fpfh: FPFHConfig = field(default_factory=FPFHConfig)
    ransac: RansacConfig = field(default_factory=RansacConfig)
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)


# --------------------------------------------------------------------------- helpers

METHODS = ("learned", "fpfh", "fpfh-ransac", "auto")
LEARNED_METHODS = ("learned", "auto")  # the methods that load weights
MATCHING_MODES = ("one_way", "mutual", "topk")


def _coerce(value: Any, tp: Any, path: str) -> Any:
    """Return ``value`` as type ``tp`` or raise ConfigError naming ``path``."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{path}: expected a mapping, got {type(value).__name__}")
        return from_dict(tp, value, prefix=path)
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: expected a list, got {value!r}")
        (item_tp, _ellipsis) = typing.get_args(tp)
        return tuple(_coerce(v, item_tp, f"{path}[{i}]") for i, v in enumerate(value))
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{path}: expected true/false, got {value!r}")
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if isinstance(value, bool) and path in SWITCHES:  # YAML `publish_tf: true`
            return "true" if value else "false"
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{path}: unsupported config type {tp!r}")  # pragma: no cover


def from_dict(cls: type[T], data: Mapping[str, Any], prefix: str = "") -> T:
    """Build dataclass ``cls`` from a nested mapping; unknown keys are an error."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        where = f" in '{prefix}'" if prefix else ""
        raise ConfigError(f"unknown config key(s){where}: {', '.join(unknown)}; "
                          f"valid: {', '.join(sorted(names))}")
    data = dict(data)
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        # a section given in part keeps the rest of this schema's own default for it (the
        # register node's model is the coarse50 student's, not WeightsConfig's)
        if isinstance(data.get(f.name), Mapping) and f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
            if dataclasses.is_dataclass(default):
                data[f.name] = merge(to_dict(default), data[f.name])
    kwargs = {k: _coerce(v, hints[k], f"{prefix}.{k}" if prefix else k) for k, v in data.items()}
    obj = cls(**kwargs)
    validate(obj)
    return obj


def to_dict(cfg: Any) -> dict[str, Any]:
    """Nested plain dict (tuples as lists) for YAML/JSON output."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            out[f.name] = to_dict(v)
        elif isinstance(v, tuple):
            out[f.name] = list(v)
        else:
            out[f.name] = v
    return out


def flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (the ROS parameter names)."""
    out: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            out.update(flatten(v, key))
        else:
            out[key] = v
    return out


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Inverse of :func:`flatten`; a key may itself be already nested."""
    out: dict[str, Any] = {}
    for key, v in flat.items():
        parts = str(key).split(".")
        node = out
        for p in parts[:-1]:
            child = node.setdefault(p, {})
            if not isinstance(child, dict):
                raise ConfigError(f"config key '{key}' clashes with a value at '{p}'")
            node = child
        if isinstance(v, Mapping):
            node.setdefault(parts[-1], {}).update(unflatten(v))
        else:
            node[parts[-1]] = v
    return out


def parse_override(text: str) -> tuple[str, Any]:
    """``"sc2pcr.k1=30"`` -> ``("sc2pcr.k1", 30)``; the value is parsed as YAML."""
    import yaml

    if "=" not in text:
        raise ConfigError(f"override '{text}' is not of the form key=value")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError as err:
        raise ConfigError(f"override '{text}': cannot parse value: {err}") from err
    return key.strip(), value


def read_yaml(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """Read a config YAML, unwrapping ``<node>: ros__parameters:`` or ``/**`` if present."""
    import yaml

    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except OSError as err:
        raise ConfigError(f"cannot read config file {path}: {err}") from err
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: invalid YAML: {err}") from err
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping")
    wrapped = {k: v for k, v in data.items()
               if isinstance(v, dict) and "ros__parameters" in v}
    if wrapped:
        key = node_name if node_name in wrapped else ("/**" if "/**" in wrapped else None)
        if key is None:
            if len(wrapped) != 1:
                raise ConfigError(f"{path}: several nodes ({', '.join(wrapped)}); "
                                  f"expected '{node_name}'")
            key = next(iter(wrapped))
        data = wrapped[key]["ros__parameters"] or {}
    return unflatten(data)


def merge(base: dict[str, Any], extra: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge ``extra`` into a copy of ``base``."""
    out = dict(base)
    for k, v in extra.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def load_config(cls: type[T], path: str | Path | None = None,
                overrides: list[str] | None = None, node_name: str | None = None,
                defaults: Mapping[str, Any] | None = None) -> T:
    """Defaults <- YAML file <- ``key=value`` overrides, validated.

    ``defaults`` (nested, like the file) replace the schema's own defaults beneath the
    file: the CLI reads the node's schema with its own sample count.
    """
    data: dict[str, Any] = dict(defaults or {})
    if path:
        data = merge(data, read_yaml(path, node_name))
    for text in overrides or []:
        key, value = parse_override(text)
        data = merge(data, unflatten({key: value}))
    return from_dict(cls, data)


# --------------------------------------------------------------------------- validation

def require(cond: bool, msg: str) -> None:
    """Raise ConfigError(msg) unless ``cond``: the range checks of every schema."""
    if not cond:
        raise ConfigError(msg)


_check = require


def validate(cfg: Any) -> None:
    """Range checks for the values a typo would make nonsensical."""
    if isinstance(cfg, DataConfig):
        _check(cfg.voxel_size > 0, "data.voxel_size must be > 0")
        _check(0 <= cfg.min_range < cfg.max_range, "data: need 0 <= min_range < max_range")
        _check(cfg.max_points > 0, "data.max_points must be > 0")
    elif isinstance(cfg, WeightsConfig):
        if isinstance(cfg, ModelConfig):
            _check(len(cfg.channels) == 4 and len(cfg.tr_channels) == 4,
                   "model.channels and model.tr_channels need 4 entries each")
            _check(all(c > 0 for c in cfg.channels + cfg.tr_channels),
                   "model widths must be > 0")
            _check(cfg.conv1_kernel_size % 2 == 1, "model.conv1_kernel_size must be odd")
        _check(cfg.device == "auto" or cfg.device == "cpu" or cfg.device.startswith("cuda"),
               f"model.device '{cfg.device}': use cpu, cuda, cuda:N or auto")
    elif isinstance(cfg, MatchingConfig):
        _check(cfg.mode in MATCHING_MODES,
               f"matching.mode '{cfg.mode}': use one of {', '.join(MATCHING_MODES)}")
        _check(cfg.num_samples > 0 and cfg.topk > 0, "matching.num_samples/topk must be > 0")
    elif isinstance(cfg, SC2PCRConfig):
        _check(cfg.d_thr > 0 and cfg.inlier_threshold > 0 and cfg.refine_threshold > 0,
               "sc2pcr thresholds must be > 0")
        _check(0 < cfg.seed_ratio <= 1, "sc2pcr.seed_ratio must be in (0, 1]")
        _check(cfg.k1 >= cfg.k2 >= 3, "sc2pcr: need k1 >= k2 >= 3")
        _check(cfg.max_correspondences >= 3, "sc2pcr.max_correspondences must be >= 3")
    elif type(cfg).__name__ == "RegisterNodeSection":
        _validate_node(cfg)
    elif isinstance(cfg, RegistrationConfig):
        _check(cfg.method in METHODS,
               f"registration.method '{cfg.method}': use one of {', '.join(METHODS)}")
        _check(cfg.min_inliers >= 3, "registration.min_inliers must be >= 3")
        _check(0.0 <= cfg.min_constraint_ratio <= 1.0,
               "registration.min_constraint_ratio must be in [0, 1]")
        _check(0.0 <= cfg.yaw_retry_below_overlap <= 1.0 and cfg.yaw_switch_margin >= 0.0,
               "registration: need 0 <= yaw_retry_below_overlap <= 1, yaw_switch_margin >= 0")
        _check(0 <= cfg.pose_alternatives <= 128,
               "registration.pose_alternatives must be in [0, 128]")
        _check(cfg.auto_min_inliers >= 0 and 0.0 <= cfg.auto_min_overlap <= 1.0
               and cfg.auto_switch_margin >= 0.0,
               "registration: need auto_min_inliers >= 0, 0 <= auto_min_overlap <= 1, "
               "auto_switch_margin >= 0")
        _check(cfg.auto_score_voxel >= 0.0, "registration.auto_score_voxel must be >= 0")


def resolve_device(name: str) -> "Any":
    """Map a config device string to a ``torch.device`` (imports torch)."""
    import torch

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"model.device '{name}' asked for, but CUDA is not available")
    return torch.device(name)


# --------------------------------------------------------------------------- ROS nodes

NODE_MODES = ("sequential", "pair")
QOS_CHOICES = ("auto", "sensor_data", "reliable")
SWITCH_CHOICES = ("auto", "true", "false")
SWITCHES = ("node.publish_tf",)  # string parameters that also take YAML booleans


@dataclass
class RegisterNodeSection:
    """The register node's ROS-side behaviour (parameters ``node.*``)."""

    mode: str = "sequential"  # "sequential": one topic `points`; "pair": source/target topics
    keyframe_distance: float = 0.0  # m; 0: register each scan to the previous scan
    keyframe_time: float = 0.0  # s; 0: no time policy. Either threshold starts a new keyframe
    pair_slop: float = 0.05  # s; max stamp difference of a source/target pair
    # input QoS. "auto": reliable while every publisher of the input is reliable (lost
    # fragments of a large cloud are then resent), best effort (depth 5) otherwise;
    # "sensor_data": always best effort, depth 5; "reliable": always, reliable_depth
    qos: str = "auto"
    reliable_depth: int = 100  # history depth of the reliable profile (evaluation)
    # scans waiting for the worker; when full the OLDEST is dropped. 1: with node.pipeline
    # three more are in hand (described, describing, registering); at 10 Hz on 2 cores a
    # node that falls behind answers as many scans with 1 as with 2 and each ~100 ms
    # sooner (docs/RESULTS.md, "The register node at 10 Hz")
    queue_size: int = 1
    # sequential mode: describe scan t+1 in a second thread while scan t registers (one
    # torch thread each: two cores busy); poses still go out in order. false: one thread
    # describes and registers each scan in turn (one core for a single-core budget)
    pipeline: bool = True
    # threads of the executor that runs the callbacks (decode and enqueue, services, QoS
    # check) beside the registration loop: 1 is rclpy's SingleThreadedExecutor, more a
    # MultiThreadedExecutor. The callbacks are short; one executor thread leaves the two
    # stages more of a 2-core CPU (docs/RESULTS.md, "The register node at 10 Hz")
    executor_threads: int = 1
    odom_frame: str = "odom"
    sensor_frame: str = ""  # "": the scan's header.frame_id
    # the body frame the odometry and TF are of (REP 105); "": the sensor frame itself
    base_frame: str = ""
    # sensor pose in base_frame: x, y, z (m), roll, pitch, yaw (rad, fixed axes X-Y-Z)
    base_T_sensor: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    # true: base_T_sensor from /tf_static (base_frame <- sensor frame, through any chain
    # of static frames; needs tf2_msgs); scans wait, skipped and counted, until it is there
    extrinsic_from_tf: bool = False
    # odom -> base on /tf: "auto" (when tf2_msgs imports), "true" (error without it), "false"
    publish_tf: str = "auto"
    invert_tf: bool = False  # publish base -> odom instead (wheel odometry owns the tree)
    cloud_voxel_size: float = 0.5  # m; ~/cloud_registered and ~/local_map voxel grid
    local_map_scans: int = 20  # registered scans merged into ~/local_map
    path_max_length: int = 10_000  # poses kept in ~/path
    diagnostics_period: float = 1.0  # s
    # std_msgs/String: path of new weights; relative, so a namespaced node hears its own
    weights_topic: str = "integer_ros/weights"
    watch_weights: bool = True  # follow announcements on weights_topic


@dataclass
class RegisterNodeConfig(RegistratorConfig):
    """Everything the register node reads: the registration config plus ``node.*``."""

    # The coarse50 student: the tiny student's widths (a quarter of the shipped network's
    # parameters) distilled from the shipped weights onto 0.5 m voxels, so a KITTI scan
    # has half the voxels. On 306 consecutive validation pairs at the node's settings it
    # registers all (RTE 7.7 cm; the tiny student at 0.3 m and 2000 samples 7.6), on 354
    # pairs 5-50 m apart mRR 72.7 against the tiny student's 68.3; in the node at 10 Hz
    # it answers every scan of 1000 where the tiny student dropped a fifth (docs/RESULTS.md,
    # "The register node at 10 Hz"). Another checkpoint needs its own data.voxel_size.
    # One torch thread per stage, and node.pipeline on: the next scan is described while
    # this one registers, so two cores work without two torch threads in one stage (on 2
    # cores those starve the executor's callback threads: in the live-eval test, FPFH
    # path, the DDS-to-callback overhead reached a median of 131 ms, p95 up to 507, at 2
    # against ~5 at 1).
    model: WeightsConfig = field(default_factory=lambda: WeightsConfig(checkpoint="coarse50",
                                                                       num_threads=1))
    # Returns beyond 40 m are cropped: 80 % of a real KITTI scan's voxels are left and
    # consecutive scans register as reliably (306 validation pairs 0-4 m apart, tiny
    # student: RR 100 % both, RRE 0.16 deg against 0.17, RTE 7.6 cm against 6.6); the CLI keeps 100 m for
    # pairs up to 50 m apart
    data: DataConfig = field(default_factory=lambda: DataConfig(voxel_size=0.5,
                                                                max_range=40.0))
    # 1200 samples, not the CLI's 5000 (the paper's protocol for pairs 5-50 m apart):
    # scans 0-4 m apart register as reliably (306 pairs of the validation drives 06 + 07,
    # coarse50: RR 100 % at 1000, 1200 and 1500, RTE 8.6 / 7.9 / 7.7 cm; the wide-FOV
    # hand-held set 10.4 / 8.8 / 8.0), and registering takes ~26 ms in the node instead
    # of ~34 at 1500 (docs/RESULTS.md, "The register node at 10 Hz")
    matching: MatchingConfig = field(default_factory=lambda: MatchingConfig(num_samples=1200))
    # auto's inlier floor 5: at 1200 samples on the 0.5 m grid right learned poses of
    # hand-held and small-robot pairs keep 5-18 inliers at overlaps of 0.5-0.94, and no
    # wrong one overlaps 0.5 on the five simulated validation sets, the sample bag and the
    # real wide-FOV scans, so a higher bar only runs FPFH on right poses (the robot set's
    # pairs: on 22 of 24 at 30 inliers, 8 at 5;
    # docs/RESULTS.md, "auto").  Weak below 0.5 overlap, not the CLI's 0.55: coarse50's
    # wrong poses on the real wide-FOV scans overlap at most 0.49, and 0.55 runs FPFH on
    # more pairs.  No runner-up poses: at the node's settings (coarse50, 1200 samples)
    # three of them gain the small robot's learned path one pair and lose one of the
    # HDL-64E drive (learned and auto); the other validation sets read the same
    registration: RegistrationConfig = field(
        default_factory=lambda: RegistrationConfig(auto_min_inliers=5, auto_min_overlap=0.5,
                                                   auto_score_voxel=0.15,
                                                   pose_alternatives=0))
    node: RegisterNodeSection = field(default_factory=RegisterNodeSection)


def _validate_node(cfg: RegisterNodeSection) -> None:
    _check(cfg.mode in NODE_MODES, f"node.mode '{cfg.mode}': use one of {', '.join(NODE_MODES)}")
    _check(cfg.qos in QOS_CHOICES, f"node.qos '{cfg.qos}': use one of {', '.join(QOS_CHOICES)}")
    _check(cfg.queue_size >= 1 and cfg.reliable_depth >= 1, "node queue sizes must be >= 1")
    _check(cfg.executor_threads >= 1, "node.executor_threads must be >= 1")
    _check(cfg.pair_slop >= 0 and cfg.keyframe_distance >= 0 and cfg.keyframe_time >= 0,
           "node.pair_slop / keyframe thresholds must be >= 0")
    _check(cfg.diagnostics_period > 0, "node.diagnostics_period must be > 0")
    _check(cfg.publish_tf in SWITCH_CHOICES,
           f"node.publish_tf '{cfg.publish_tf}': use one of {', '.join(SWITCH_CHOICES)}")
    _check(len(cfg.base_T_sensor) == 6,
           "node.base_T_sensor needs 6 numbers: x, y, z, roll, pitch, yaw")
    _check(not cfg.extrinsic_from_tf or cfg.base_frame,
           "node.extrinsic_from_tf needs node.base_frame (the frame the extrinsic is in)")
    _check(cfg.cloud_voxel_size > 0 and cfg.local_map_scans >= 1,
           "node: need cloud_voxel_size > 0 and local_map_scans >= 1")
