"""Sensor trajectories: real KITTI ground truth (in the LiDAR frame) or a procedural drive.

A :class:`Trajectory` holds the poses ``T_world_velo`` of the simulated scans and a
longer, denser polyline of sensor positions (``path``) along which the scene is laid out,
so that the road and buildings continue beyond the first and last scan.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from integer_ros.errors import SimulationError
from integer_ros.geometry import invert, make_transform, rotation_about_axis, yaw_rotation
from integer_ros.sim.config import SimConfig, TrajectoryConfig, default_poses_dir


@dataclass
class Trajectory:
    """Poses of the scans plus the drive they belong to.

    Attributes:
        poses: ``(N, 4, 4) float64`` ``T_world_velo`` of each simulated scan.
        times: ``(N,) float64`` seconds since the first scan.
        path: ``(M, 3) float64`` sensor positions along the whole drive, in order.
    """

    poses: np.ndarray
    times: np.ndarray
    path: np.ndarray


def read_kitti_poses(path: str | Path) -> np.ndarray:
    """``(N, 4, 4)`` poses from a KITTI ``poses.txt`` (12 numbers per line)."""
    try:
        rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as err:
        raise SimulationError(f"cannot read KITTI poses {path}: {err}") from err
    if rows.shape[1] != 12:
        raise SimulationError(f"{path}: expected 12 numbers per line, got {rows.shape[1]}")
    poses = np.tile(np.eye(4), (len(rows), 1, 1))
    poses[:, :3, :4] = rows.reshape(-1, 3, 4)
    return poses


def read_calib_tr(path: str | Path) -> np.ndarray:
    """``Tr`` (velodyne -> cam0, 4x4) from a KITTI ``calib.txt``."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as err:
        raise SimulationError(f"cannot read KITTI calibration {path}: {err}") from err
    for line in lines:
        if line.startswith("Tr:"):
            vals = np.array(line.split()[1:], dtype=np.float64)
            if vals.size != 12:
                raise SimulationError(f"{path}: Tr needs 12 numbers, got {vals.size}")
            return np.vstack([vals.reshape(3, 4), [0.0, 0.0, 0.0, 1.0]])
    raise SimulationError(f"{path}: no 'Tr:' line")


def kitti_calib_path(poses_dir: Path) -> Path:
    """The only calibration shipped: that of sequences 00-02, used for every sequence."""
    return poses_dir / "calib_00-02.txt"


def kitti_trajectory(cfg: TrajectoryConfig, margin: float) -> Trajectory:
    """The LiDAR-frame KITTI trajectory ``T_velo = inv(Tr) T_cam Tr``.

    Every sequence uses the ``Tr`` of sequence 00 (the only calibration at hand); the
    real Tr of sequences 03-10 differ by well under a degree and a few centimetres.
    """
    root = kitti_root(cfg)
    pose_file = root / "poses" / f"{cfg.sequence:02d}.txt"
    if not pose_file.is_file():
        raise SimulationError(f"no KITTI trajectory {pose_file}; set trajectory.poses_dir "
                              "or use trajectory.source=procedural")
    Tr = read_calib_tr(kitti_calib_path(root))
    T_cam = read_kitti_poses(pose_file)
    T_velo = invert(Tr) @ T_cam @ Tr  # (N, 4, 4)
    idx = cfg.start + cfg.stride * np.arange(cfg.frames)
    if idx[-1] >= len(T_velo):
        avail = max(0, (len(T_velo) - 1 - cfg.start) // cfg.stride + 1)
        raise SimulationError(f"KITTI sequence {cfg.sequence:02d} has {len(T_velo)} poses: "
                              f"at most {avail} frames from start {cfg.start} with stride "
                              f"{cfg.stride}")
    positions = T_velo[:, :3, 3]
    s = _arc_length(positions)
    keep = (s >= s[idx[0]] - margin) & (s <= s[idx[-1]] + margin)
    path = _extend(positions[keep], margin - (s[idx[0]] - s[keep][0]),
                   margin - (s[keep][-1] - s[idx[-1]]))
    times = np.arange(cfg.frames) * cfg.stride / cfg.rate_hz
    return Trajectory(poses=T_velo[idx], times=times, path=path)


def procedural_trajectory(cfg: TrajectoryConfig, mount_height: float, margin: float,
                          seed: int) -> Trajectory:
    """A smooth drive: straights and turns, gentle hills, speed and roll wobble."""
    rng = np.random.default_rng([seed, 7])
    ds = 0.5
    drive = cfg.frames / cfg.rate_hz * cfg.speed * 1.3  # 1.3: room for speed wobble
    n = int(np.ceil((drive + 2 * margin) / ds)) + 1
    s = np.arange(n) * ds
    curvature = np.zeros(n)
    pos = rng.exponential(cfg.turn_every) * 0.5
    while pos < s[-1]:
        angle = np.radians(rng.uniform(20, max(20.0, cfg.max_turn_deg))) * rng.choice([-1, 1])
        radius = rng.uniform(15.0, 45.0)
        arc = radius * abs(angle)
        curvature[(s >= pos) & (s < pos + arc)] += angle / arc
        pos += arc + max(25.0, rng.exponential(cfg.turn_every))
    kernel = np.ones(21) / 21.0  # 10 m window: no kinks in heading
    heading = np.cumsum(np.convolve(curvature, kernel, mode="same")) * ds
    xy = np.cumsum(np.stack([np.cos(heading), np.sin(heading)], 1), axis=0) * ds
    waves = rng.uniform(150.0, 400.0, size=2)
    phases = rng.uniform(0, 2 * np.pi, size=2)
    z = cfg.hill_amplitude * 0.5 * np.sin(2 * np.pi * s[:, None] / waves + phases).sum(1)
    ground = np.c_[xy, z]

    t = np.arange(cfg.frames) / cfg.rate_hz
    speed = cfg.speed * (1.0 + 0.15 * np.sin(2 * np.pi * t / rng.uniform(8, 20)))
    s_scan = margin + np.concatenate([[0.0], np.cumsum(speed[:-1]) / cfg.rate_hz])
    slope = np.gradient(z, ds)
    roll = np.radians(cfg.roll_deg) * np.sin(2 * np.pi * t / rng.uniform(3, 6))
    poses = np.empty((cfg.frames, 4, 4))
    for i, si in enumerate(s_scan):
        yaw = np.interp(si, s, heading)
        pitch = -np.arctan(np.interp(si, s, slope)) + 0.3 * roll[i]
        R = yaw_rotation(yaw) @ rotation_about_axis([0, 1, 0], pitch) @ \
            rotation_about_axis([1, 0, 0], roll[i])
        g = np.array([np.interp(si, s, ground[:, k]) for k in range(3)])
        poses[i] = make_transform(R, g + [0.0, 0.0, mount_height])
    path = ground + [0.0, 0.0, mount_height]
    return Trajectory(poses=poses, times=t, path=path)


def _wander_heading(cfg: TrajectoryConfig, t: np.ndarray, rng: np.random.Generator
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Heading (rad) and speed factor on the time grid ``t``: walks of exponential length
    (mean ``walk_time``, at least 1 s), then turns of 20..max_turn_deg either way at
    ``turn_rate_deg`` per second, moving at ``turn_speed_ratio`` of the speed."""
    rate = np.zeros_like(t)
    factor = np.ones_like(t)
    pos = rng.uniform(0.0, cfg.walk_time)
    while pos < t[-1]:
        angle = rng.uniform(20.0, max(20.0, cfg.max_turn_deg)) * rng.choice([-1, 1])
        span = abs(angle) / cfg.turn_rate_deg
        turning = (t >= pos) & (t < pos + span)
        rate[turning] = np.radians(np.sign(angle) * cfg.turn_rate_deg)
        factor[turning] = cfg.turn_speed_ratio
        pos += span + max(1.0, rng.exponential(cfg.walk_time))
    dt = np.diff(t, prepend=t[0])
    return np.cumsum(rate * dt), factor


def wander_trajectory(cfg: TrajectoryConfig, mount_height: float, margin: float,
                      seed: int) -> Trajectory:
    """A hand-held sensor or a small robot: walks and sharp turns (see TrajectoryConfig),
    heading sway, roll/pitch sway and a gait bob; the path runs straight on by ``margin``
    before the first and after the last scan, so the scene lines it all."""
    rng = np.random.default_rng([seed, 8])
    dt = 0.02  # s: a fine grid, scans are sampled from it
    duration = (cfg.frames - 1) / cfg.rate_hz
    t = np.arange(0.0, duration + 2 * dt, dt)
    heading, factor = _wander_heading(cfg, t, rng)
    speed = cfg.speed * factor * (1.0 + 0.1 * np.sin(2 * np.pi * t / rng.uniform(5, 12)))
    xy = np.cumsum(np.stack([np.cos(heading), np.sin(heading)], 1) * (speed * dt)[:, None], 0)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    wave, phase = rng.uniform(60.0, 200.0), rng.uniform(0, 2 * np.pi)
    ground_z = 0.5 * cfg.hill_amplitude * np.sin(2 * np.pi * s / wave + phase)
    ts = np.arange(cfg.frames) / cfg.rate_hz
    gait, sway = rng.uniform(1.6, 2.2), rng.uniform(0.5, 1.0)  # Hz
    ph = rng.uniform(0, 2 * np.pi, size=4)
    poses = np.empty((cfg.frames, 4, 4))
    for i, ti in enumerate(ts):
        yaw = np.interp(ti, t, heading) + np.radians(cfg.sway_yaw_deg) * np.sin(
            2 * np.pi * sway * ti + ph[0])
        roll = np.radians(cfg.roll_deg) * np.sin(2 * np.pi * sway * ti + ph[1])
        pitch = np.radians(cfg.roll_deg) * np.sin(2 * np.pi * 0.7 * sway * ti + ph[2])
        R = yaw_rotation(yaw) @ rotation_about_axis([0, 1, 0], pitch) @ \
            rotation_about_axis([1, 0, 0], roll)
        bob = cfg.bob * np.sin(2 * np.pi * gait * ti + ph[3])
        g = [np.interp(ti, t, xy[:, 0]), np.interp(ti, t, xy[:, 1]),
             np.interp(ti, t, ground_z) + mount_height + bob]
        poses[i] = make_transform(R, np.asarray(g))
    # one path point per ~0.25 m (turns on the spot repeat none), straight on at both ends
    keep = np.r_[True, np.diff(np.floor(s / 0.25)) > 0]
    walk = np.c_[xy, ground_z + mount_height][keep]
    lead = np.arange(1, int(margin) + 1)[:, None]
    ends = [np.c_[walk[k, :2] + sign * lead * [np.cos(heading[k]), np.sin(heading[k])],
                  np.full(len(lead), walk[k, 2])] for k, sign in ((0, -1), (-1, 1))]
    path = np.concatenate([ends[0][::-1], walk, ends[1]])
    return Trajectory(poses=poses, times=ts, path=path)


def build_trajectory(cfg: SimConfig) -> Trajectory:
    """The trajectory ``cfg.trajectory`` asks for."""
    tcfg = cfg.trajectory
    if tcfg.source == "kitti":
        return kitti_trajectory(tcfg, cfg.scene.path_margin)
    make = wander_trajectory if tcfg.source == "wander" else procedural_trajectory
    return make(tcfg, cfg.sensor.mount_height, cfg.scene.path_margin, cfg.seed)


def _arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative distance along a polyline, ``(N,)`` starting at 0."""
    steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def _extend(points: np.ndarray, before: float, after: float) -> np.ndarray:
    """Continue a polyline straight by ``before`` / ``after`` metres at its two ends."""
    out = [points]
    for length, end, sign in ((before, 0, -1), (after, -1, 1)):
        if length <= 0 or len(points) < 2:
            continue
        ref = points[min(len(points) - 1, 10)] if end == 0 else points[max(0, len(points) - 11)]
        direction = points[end] - ref
        norm = np.linalg.norm(direction[:2])
        if norm < 1e-6:
            continue
        direction = direction / norm
        steps = np.arange(1, int(length) + 1)[:, None] * direction
        ext = points[end] + steps
        out = [ext[::-1]] + out if sign < 0 else out + [ext]
    return np.concatenate(out)


def kitti_root(cfg: TrajectoryConfig) -> Path:
    """Folder holding ``poses/NN.txt`` and the calibration."""
    return Path(cfg.poses_dir) if cfg.poses_dir else default_poses_dir()


def kitti_poses_missing(cfg: TrajectoryConfig, sequences: tuple[int, ...] = ()) -> Path | None:
    """The first poses file (``cfg.sequence`` or ``sequences``) or calibration not there."""
    root = kitti_root(cfg)
    wanted = [root / "poses" / f"{s:02d}.txt" for s in (sequences or (cfg.sequence,))]
    for path in wanted + [kitti_calib_path(root)]:
        if not path.is_file():
            return path
    return None


def kitti_num_poses(cfg: TrajectoryConfig) -> int:
    """Number of ground-truth poses of ``cfg.sequence`` (lines of its poses file)."""
    pose_file = kitti_root(cfg) / "poses" / f"{cfg.sequence:02d}.txt"
    try:
        with open(pose_file) as fh:
            return sum(1 for line in fh if line.strip())
    except OSError as err:
        raise SimulationError(f"cannot read KITTI trajectory {pose_file}: {err}") from err
