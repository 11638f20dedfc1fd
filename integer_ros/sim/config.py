"""Simulator configuration: scene, sensor, trajectory and split, in the project's schema.

The dataclasses below are built with the same machinery as every other config of the
package (:func:`integer_ros.config.from_dict` / :func:`~integer_ros.config.load_config`):
nested YAML mappings, ``--set scene.tree_spacing=8`` overrides, unknown keys and wrong
types are a :class:`~integer_ros.errors.ConfigError`.  Range checks live in each class's
``__post_init__`` because the core ``validate`` only knows the registration classes.

Values that real data does not pin down are choices made here; the comments say so.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from integer_ros.config import load_config
from integer_ros.errors import ConfigError

SENSOR_PRESETS = ("hdl64", "hdl32", "vlp16", "os128", "wide90", "custom")
TRAJECTORY_SOURCES = ("kitti", "procedural", "wander")


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ConfigError(msg)


@dataclass
class SceneConfig:
    """Procedural outdoor scene laid out along the trajectory (metres unless noted)."""

    seed: int = -1  # -1: derived from SimConfig.seed
    corridor: float = 60.0  # geometry only within this distance of the path
    path_margin: float = 120.0  # path extended this far beyond the first/last scan
    road_width_min: float = 8.0  # carriageway width drawn per scene in [min, max]
    road_width_max: float = 12.0
    sidewalk_width: float = 3.0
    curb_height: float = 0.15  # typical kerb in European cities (KITTI: Karlsruhe)
    terrain_relief: float = 0.25  # amplitude of the gentle relief off the road
    building_prob: float = 0.6  # share of frontage lots that hold a building
    open_prob: float = 0.15  # share of empty lots (gaps, fields, squares)
    park_prob: float = 0.15  # share of lots with trees and bushes; the rest: fence/wall
    lot_length_min: float = 8.0
    lot_length_max: float = 40.0
    setback_max: float = 10.0  # facade distance behind the sidewalk edge, drawn in [0, max]
    building_height_min: float = 5.0
    building_height_max: float = 22.0
    tree_spacing: float = 9.0  # mean gap between street trees (0: none)
    pole_spacing: float = 25.0  # mean gap between poles / lamps / signs (0: none)
    parked_car_prob: float = 0.5  # chance a roadside slot holds a parked car
    bush_density: float = 0.04  # bushes per square metre inside park lots
    side_street_spacing: float = 140.0  # mean distance between junctions (0: none)
    second_row: bool = True  # buildings behind the first row fill the far background
    moving_cars: int = 3  # moving vehicles on the road, per sequence
    pedestrians: int = 4  # walking people on the sidewalks, per sequence
    # small objects (crates, bins, bollards, benches, boulders) per metre of street and
    # side, on the sidewalk and the first metres behind it; 0: none (an open road)
    clutter_density: float = 0.0

    def __post_init__(self) -> None:
        _check(self.corridor > 10, "scene.corridor must be > 10 m")
        _check(self.path_margin >= 0, "scene.path_margin must be >= 0")
        _check(0 < self.road_width_min <= self.road_width_max,
               "scene: need 0 < road_width_min <= road_width_max")
        _check(self.sidewalk_width >= 0.5, "scene.sidewalk_width must be >= 0.5 m")
        _check(self.curb_height >= 0 and self.terrain_relief >= 0,
               "scene.curb_height and terrain_relief must be >= 0")
        probs = (self.building_prob, self.open_prob, self.park_prob)
        _check(all(p >= 0 for p in probs) and sum(probs) <= 1.0 + 1e-9,
               "scene: building_prob, open_prob, park_prob must be >= 0 and sum to <= 1")
        _check(0 < self.lot_length_min <= self.lot_length_max,
               "scene: need 0 < lot_length_min <= lot_length_max")
        _check(0 < self.building_height_min <= self.building_height_max,
               "scene: need 0 < building_height_min <= building_height_max")
        _check(self.setback_max >= 0 and self.tree_spacing >= 0 and self.pole_spacing >= 0
               and self.bush_density >= 0 and self.side_street_spacing >= 0, "scene spacings and densities must be >= 0")
        _check(0 <= self.parked_car_prob <= 1, "scene.parked_car_prob must be in [0, 1]")
        _check(self.moving_cars >= 0 and self.pedestrians >= 0,
               "scene.moving_cars and pedestrians must be >= 0")
        _check(0 <= self.clutter_density <= 5, "scene.clutter_density must be in [0, 5]")


@dataclass
class SensorConfig:
    """Spinning LiDAR: a preset, or ``custom`` with explicit beams."""

    preset: str = "hdl64"  # hdl64 | hdl32 | vlp16 | custom
    elevations_deg: tuple[float, ...] = ()  # custom only: beam elevations, any order
    azimuth_steps: int = 0  # 0: the preset's value
    max_range: float = 0.0  # 0: the preset's value (m)
    min_range: float = 2.5  # KITTI scans hold almost nothing closer (ego vehicle)
    mount_height: float = 1.73  # KITTI Velodyne above the road
    range_noise: float = 0.02  # gaussian sigma (m), HDL-64E spec "< 2 cm"
    dropout: float = 0.01  # random loss of a return, independent of the surface
    detection_range: float = 140.0  # range at which a white (0.9), face-on target fades
    intensity_noise: float = 0.03
    azimuth_jitter_deg: float = 0.0  # per-scan random start angle jitter (0: fixed)
    # Weak echoes are reported with reflectance 0 (KITTI: ~30% at 30-40 m, ~85% at 70 m):
    # range at which a 0.3-reflectivity face-on target is zeroed half of the time.
    intensity_fade_range: float = 50.0
    # The ego car occludes the lowest beams to the front and back: an axis-aligned box in
    # the sensor frame (xmin, xmax, ymin, ymax, zmin, zmax); () disables it.
    # Fitted to KITTI: rings below ~-17 deg lose their rear and front sectors.
    ego_box: tuple[float, ...] = (-2.75, 2.05, -0.9, 0.9, -1.9, -0.85)

    def __post_init__(self) -> None:
        _check(self.preset in SENSOR_PRESETS,
               f"sensor.preset '{self.preset}': use one of {', '.join(SENSOR_PRESETS)}")
        if self.preset == "custom":
            _check(len(self.elevations_deg) > 0, "sensor: custom preset needs elevations_deg")
            _check(self.azimuth_steps > 0 and self.max_range > 0,
                   "sensor: custom preset needs azimuth_steps and max_range > 0")
        _check(all(-90 < e < 90 for e in self.elevations_deg),
               "sensor.elevations_deg must lie in (-90, 90)")
        _check(self.azimuth_steps >= 0 and self.max_range >= 0,
               "sensor.azimuth_steps and max_range must be >= 0")
        _check(self.min_range >= 0 and self.mount_height > 0,
               "sensor: need min_range >= 0 and mount_height > 0")
        _check(self.range_noise >= 0 and self.intensity_noise >= 0,
               "sensor noise values must be >= 0")
        _check(0 <= self.dropout < 1, "sensor.dropout must be in [0, 1)")
        _check(self.detection_range > 0 and self.intensity_fade_range > 0,
               "sensor.detection_range and intensity_fade_range must be > 0")
        _check(len(self.ego_box) in (0, 6), "sensor.ego_box needs 6 numbers or none")


@dataclass
class TrajectoryConfig:
    """Where the sensor goes: a real KITTI trajectory, a procedural road or a wander.

    ``wander`` is a hand-held sensor or a small robot (trajectory.py): walks of a few
    seconds, then turns of up to ``max_turn_deg`` at ``turn_rate_deg`` per second (moving
    on at ``turn_speed_ratio`` of the speed; 0 turns on the spot), with a fast heading
    sway, roll/pitch sway and a vertical bob.
    """

    source: str = "kitti"  # kitti | procedural | wander
    sequence: int = 0  # kitti: which ground-truth trajectory (00-10)
    poses_dir: str = ""  # "": $INTEGER_ROS_KITTI_POSES or <repo>/../shared/data/kitti_gt_poses
    start: int = 0  # kitti: first frame of the real trajectory
    frames: int = 200  # scans to simulate
    stride: int = 1  # kitti: take every stride-th pose
    rate_hz: float = 10.0  # scan rate (KITTI: 10 Hz)
    speed: float = 10.0  # procedural: mean speed (m/s)
    turn_every: float = 120.0  # procedural: mean distance between turns (m)
    max_turn_deg: float = 90.0  # procedural: largest heading change of one turn
    hill_amplitude: float = 1.5  # procedural: road height variation (m)
    roll_deg: float = 0.5  # procedural / wander: roll/pitch wobble amplitude
    # wander only (procedural: turn_every and max_turn_deg shape the road)
    walk_time: float = 4.0  # mean seconds between turns
    turn_rate_deg: float = 60.0  # heading rate of a turn (deg/s)
    turn_speed_ratio: float = 0.5  # speed during a turn / speed (0: turn on the spot)
    sway_yaw_deg: float = 0.0  # hand-held heading sway amplitude (~0.5-1 Hz)
    bob: float = 0.0  # vertical bob amplitude (m) at the gait's ~2 Hz

    def __post_init__(self) -> None:
        _check(self.source in TRAJECTORY_SOURCES,
               f"trajectory.source '{self.source}': use kitti, procedural or wander")
        _check(0 <= self.sequence <= 99, "trajectory.sequence must be in 0..99")
        _check(self.start >= 0 and self.frames > 0 and self.stride > 0,
               "trajectory: need start >= 0, frames > 0, stride > 0")
        _check(self.rate_hz > 0 and self.speed > 0 and self.turn_every > 0,
               "trajectory: rate_hz, speed and turn_every must be > 0")
        _check(0 <= self.max_turn_deg <= 150, "trajectory.max_turn_deg must be in [0, 150]")
        _check(self.hill_amplitude >= 0 and self.roll_deg >= 0,
               "trajectory: hill_amplitude and roll_deg must be >= 0")
        _check(self.walk_time > 0 and self.turn_rate_deg > 0
               and 0 <= self.turn_speed_ratio <= 1,
               "trajectory: need walk_time > 0, turn_rate_deg > 0, 0 <= turn_speed_ratio <= 1")
        _check(self.sway_yaw_deg >= 0 and self.bob >= 0,
               "trajectory: sway_yaw_deg and bob must be >= 0")


@dataclass
class SplitConfig:
    """The paper's KITTI protocol: train 00-05, validate 06-07, test 08-10."""

    train: tuple[int, ...] = (0, 1, 2, 3, 4, 5)
    val: tuple[int, ...] = (6, 7)
    test: tuple[int, ...] = (8, 9, 10)
    frames_per_sequence: int = 200  # cap per sequence: keeps a full split to minutes
    seed_stride: int = 1000  # scene seed of sequence NN = seed + seed_stride * (NN + 1)

    def __post_init__(self) -> None:
        seqs = self.train + self.val + self.test
        _check(len(seqs) == len(set(seqs)), "split: a sequence is listed twice")
        _check(all(0 <= s <= 99 for s in seqs), "split sequences must be in 0..99")
        _check(self.frames_per_sequence > 0 and self.seed_stride > 0,
               "split: frames_per_sequence and seed_stride must be > 0")


@dataclass
class SimConfig:
    """Everything one simulated KITTI-format sequence (or a split of them) needs."""

    seed: int = 0  # one seed drives scene, noise and procedural trajectory
    scene: SceneConfig = field(default_factory=SceneConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    trajectory: TrajectoryConfig = field(default_factory=TrajectoryConfig)
    split: SplitConfig = field(default_factory=SplitConfig)

    @property
    def scene_seed(self) -> int:
        """The scene's own seed if given, else the global one."""
        return self.scene.seed if self.scene.seed >= 0 else self.seed


def load_sim_config(path: str | Path | None = None,
                    overrides: list[str] | None = None) -> SimConfig:
    """Defaults <- YAML file <- ``key=value`` overrides (see :func:`load_config`)."""
    return load_config(SimConfig, path, overrides)


def default_poses_dir() -> Path:
    """Folder with ``poses/NN.txt`` and ``calib_00-02.txt`` (env var, else shared/data)."""
    import os

    env = os.environ.get("INTEGER_ROS_KITTI_POSES")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2].parent / "shared" / "data" / "kitti_gt_poses"
