"""Simulate a whole sequence into a KITTI odometry folder.

The output is byte-identical for the same config: every random draw comes from a
generator seeded by (config seed, purpose, frame), and scans do not depend on each other.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from integer_ros.config import to_dict
from integer_ros.errors import SimulationError
from integer_ros.sim.config import SimConfig
from integer_ros.sim.kitti_format import (
    KITTI_TR_00,
    write_calib,
    write_poses,
    write_scan,
    write_times,
)
from integer_ros.sim.lidar import simulate_scan
from integer_ros.sim.moving import actor_scene, make_actors
from integer_ros.sim.scene import build_scene
from integer_ros.sim.sensors import resolve_sensor
from integer_ros.sim.trajectory import build_trajectory, kitti_calib_path, kitti_root, read_calib_tr

_OWN_FILES = ("poses.txt", "calib.txt", "times.txt", "sim_config.yaml")


def prepare_output(out_dir: str | Path, force: bool) -> Path:
    """Create ``out_dir``; refuse a non-empty one unless ``force``.

    With ``force`` only what a previous run wrote is removed (``velodyne/*.bin`` and the
    sequence text files), never anything else.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise SimulationError(f"output {out} exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise SimulationError(f"output folder {out} is not empty; pass force=True "
                                  "(--force) to overwrite")
        for f in (out / "velodyne").glob("*.bin"):
            f.unlink()
        for name in _OWN_FILES:
            (out / name).unlink(missing_ok=True)
    (out / "velodyne").mkdir(parents=True, exist_ok=True)
    return out


def calib_for(cfg: SimConfig) -> np.ndarray:
    """``Tr`` (velodyne -> cam0): the KITTI file's for real trajectories, else seq 00's."""
    if cfg.trajectory.source == "kitti":
        return read_calib_tr(kitti_calib_path(kitti_root(cfg.trajectory)))
    return KITTI_TR_00.copy()


def iter_scans(cfg: SimConfig, frames: range | None = None):
    """Yield ``(index, T_world_velo, points (N, 4) float32)`` for the frames of ``cfg``.

    The scene is built (or taken from the cache) once.  ``frames`` selects a subset.
    """
    traj = build_trajectory(cfg)
    scene = build_scene(cfg, traj)
    sensor = resolve_sensor(cfg.sensor)
    line, ground = scene.ground.line, scene.ground
    actors = make_actors(cfg.scene, ground.road_half, np.random.default_rng([cfg.seed, 3]))
    # Ego arc length from the distance driven, not from the nearest line point, which
    # would jump to another stretch of road where the drive crosses itself.
    xy = traj.poses[:, :2, 3]
    s0 = float(line.s[line.nearest(xy[:1])[1][0]])
    s_ego = s0 + np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]
    for i in frames if frames is not None else range(len(traj.poses)):
        act = actor_scene(actors, line, float(s_ego[i]), s0, float(traj.times[i]))
        rng = np.random.default_rng([cfg.seed, 100, i])
        yield i, traj.poses[i], simulate_scan(scene, sensor, traj.poses[i], rng, act)


def simulate_sequence(cfg: SimConfig, out_dir: str | Path, progress: bool = False,
                      force: bool = False) -> dict:
    """Write one simulated sequence in the KITTI odometry layout.

    Args:
        cfg: simulator config (scene, sensor, trajectory, seed).
        out_dir: sequence folder to create (``velodyne/``, ``poses.txt``, ...).
        progress: show a tqdm progress bar.
        force: overwrite a non-empty folder (only files a previous run wrote).

    Returns:
        Summary: ``out_dir``, ``frames``, ``points_mean``, ``triangles``.

    Raises:
        SimulationError: bad trajectory, non-empty output without ``force``.
    """
    out = prepare_output(out_dir, force)
    traj = build_trajectory(cfg)
    Tr = calib_for(cfg)
    counts = []
    scans = iter_scans(cfg)
    if progress:
        from tqdm import tqdm

        scans = tqdm(scans, total=len(traj.poses), desc=f"simulate {out.name}", unit="scan")
    for i, _pose, points in scans:
        write_scan(out / "velodyne" / f"{i:06d}.bin", points)
        counts.append(len(points))
    write_poses(out / "poses.txt", traj.poses, Tr)
    write_calib(out / "calib.txt", Tr)
    write_times(out / "times.txt", traj.times)
    _write_config(out / "sim_config.yaml", cfg)
    return {"out_dir": str(out), "frames": len(counts),
            "points_mean": float(np.mean(counts)) if counts else 0.0,
            "triangles": build_scene(cfg, traj).num_triangles}


def _write_config(path: Path, cfg: SimConfig) -> None:
    """The effective config next to the data, so a sequence can be regenerated."""
    import yaml

    path.write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
