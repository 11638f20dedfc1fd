"""Simulator presets for more sensors and motions: a 128-beam sensor, a wide vertical FOV
short-range sensor, hand-held / small-robot wander trajectories, car drives with large
turns, and a small cluttered scene (config/sim_os128.yaml, sim_wide_handheld.yaml,
sim_robot.yaml)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from integer_ros.sim.config import load_sim_config
from integer_ros.sim.sensors import resolve_sensor
from integer_ros.sim.trajectory import build_trajectory

CONFIG = Path(__file__).resolve().parents[2] / "config"


def preset(name: str, *overrides: str):
    return load_sim_config(CONFIG / f"{name}.yaml", list(overrides))


def one_scan(cfg, frame: int = 0) -> np.ndarray:
    from integer_ros.sim import iter_scans

    ((_, _, pts),) = list(iter_scans(cfg, range(frame, frame + 1)))
    return pts[:, :3]


def _elevations(pts: np.ndarray) -> np.ndarray:
    return np.degrees(np.arcsin(pts[:, 2] / np.linalg.norm(pts, axis=1)))


def _headings(poses: np.ndarray) -> np.ndarray:
    return np.unwrap(np.arctan2(poses[:, 1, 0], poses[:, 0, 0]))


def _largest_turn(poses: np.ndarray, frames: int) -> float:
    """Largest heading change (deg) within any window of ``frames`` scans."""
    yaw = np.degrees(_headings(poses))
    return float(np.abs(yaw[frames:] - yaw[:-frames]).max())


def test_os128_casts_128_beams_over_45_degrees():
    cfg = preset("sim_os128", "trajectory.frames=2")
    sensor = resolve_sensor(cfg.sensor)
    assert sensor.num_beams == 128 and sensor.max_range == 120.0
    assert np.allclose(np.diff(sensor.elevations_deg), -45.0 / 127)
    el = _elevations(one_scan(cfg))
    assert el.max() > 21.5 and el.min() < -21.5 and np.abs(el).max() < 23.0
    # 128 rings: distinct elevations of the returns cluster on 128 beams
    rings = np.unique(np.round((22.5 - el) / (45.0 / 127)))
    assert 110 <= len(rings) <= 130


def test_wide90_sees_45_degrees_up_and_down_at_short_range():
    cfg = preset("sim_wide_handheld", "trajectory.frames=2")
    sensor = resolve_sensor(cfg.sensor)
    assert sensor.num_beams == 128 and sensor.max_range == 40.0 and not sensor.ego_box
    pts = one_scan(cfg)
    el, r = _elevations(pts), np.linalg.norm(pts, axis=1)
    assert el.max() > 40.0 and el.min() < -40.0
    assert r.max() <= 40.0 + 0.2 and np.median(r) < 12.0  # short range in clutter
    assert len(pts) > 30_000


def test_handheld_wander_turns_fast_and_sways():
    cfg = preset("sim_wide_handheld")
    t = cfg.trajectory
    traj = build_trajectory(cfg)
    step = np.linalg.norm(np.diff(traj.poses[:, :2, 3], axis=0), axis=1)
    assert 0.3 * t.speed / t.rate_hz < np.median(step) < 1.5 * t.speed / t.rate_hz
    rate = np.degrees(np.abs(np.diff(_headings(traj.poses)))) * t.rate_hz  # deg/s
    sway_rate = 2 * np.pi * 1.0 * t.sway_yaw_deg  # at most 1 Hz of heading sway
    assert rate.max() <= t.turn_rate_deg + sway_rate + 1.0
    assert _largest_turn(traj.poses, 30) > 60.0  # tens of degrees within 3 s
    tilt = np.degrees(np.arccos(np.clip(traj.poses[:, 2, 2], -1, 1)))
    assert 1.0 < tilt.max() <= np.sqrt(2) * t.roll_deg + 0.5
    z = traj.poses[:, 2, 3]
    assert np.abs(z - cfg.sensor.mount_height).max() < t.hill_amplitude + t.bob + 0.01


def test_robot_turns_on_the_spot():
    cfg = preset("sim_robot")
    traj = build_trajectory(cfg)
    step = np.linalg.norm(np.diff(traj.poses[:, :2, 3], axis=0), axis=1)
    turn = np.degrees(np.abs(np.diff(_headings(traj.poses))))
    on_spot = (step < 1e-3) & (turn > 3.0)
    assert on_spot.sum() >= 5
    assert np.isclose(turn[on_spot].max(), cfg.trajectory.turn_rate_deg
                      / cfg.trajectory.rate_hz, atol=0.5)
    assert _largest_turn(traj.poses, 40) > 90.0


def test_car_drive_with_large_turns():
    cfg = preset("sim_os128")
    traj = build_trajectory(cfg)
    assert _largest_turn(traj.poses, 50) > 45.0  # a turn of tens of degrees within 5 s
    step = np.linalg.norm(np.diff(traj.poses[:, :3, 3], axis=0), axis=1)
    assert 0.5 < np.median(step) < 1.0


def test_clutter_adds_small_objects_and_only_when_asked():
    from integer_ros.sim.scene import build_scene

    cfg = preset("sim_wide_handheld", "trajectory.frames=20")
    traj = build_trajectory(cfg)
    clutter = build_scene(cfg, traj, use_cache=False).num_triangles
    bare = preset("sim_wide_handheld", "trajectory.frames=20", "scene.clutter_density=0")
    assert build_scene(bare, traj, use_cache=False).num_triangles < clutter
    with pytest.raises(Exception, match="clutter_density"):
        preset("sim_wide_handheld", "scene.clutter_density=-1")


def test_no_parked_car_on_a_narrow_lane():
    from integer_ros.sim.scene import build_scene

    cfg = preset("sim_robot", "trajectory.frames=30", "scene.parked_car_prob=1.0")
    traj = build_trajectory(cfg)
    scene = build_scene(cfg, traj, use_cache=False)
    hits = scene.cast(traj.poses[0, :3, 3], np.eye(3, dtype=np.float32)[[0, 1]])
    assert np.all(hits.t > 0.5)  # the sensor is not inside an object


def test_turned_sequence_keeps_every_pair_true(tmp_path):
    from integer_ros.geometry import invert, make_transform, transform_points, yaw_rotation
    from integer_ros.io.kitti import open_sequence
    from integer_ros.sim.sequence import simulate_sequence
    from integer_ros.sim.turned import turn_sequence

    cfg = load_sim_config(None, ["trajectory.source=procedural", "trajectory.frames=3",
                                 "scene.path_margin=60", "sensor.preset=vlp16"])
    simulate_sequence(cfg, tmp_path / "seq")
    yaws = turn_sequence(tmp_path / "seq", tmp_path / "turned", seed=3)
    assert np.abs(yaws).max() > 20
    a, b = open_sequence(tmp_path / "seq"), open_sequence(tmp_path / "turned")
    R = [make_transform(yaw_rotation(np.radians(y)), np.zeros(3)) for y in yaws]
    for i in range(3):
        pa, pb = a.read(i).points, b.read(i).points
        assert np.abs(transform_points(R[i], pa) - pb).max() < 1e-4  # scan i turned by R_i
        # the pair (i -> 0) of the turned sequence is R_0 T R_i^-1: its points land on
        # scan 0's turned points exactly where the original's land on scan 0's
        T_a = invert(a.poses[0]) @ a.poses[i]
        T_b = invert(b.poses[0]) @ b.poses[i]
        assert np.allclose(T_b, R[0] @ T_a @ invert(R[i]), atol=1e-5)
        assert np.isclose(np.linalg.norm(T_a[:3, 3]), np.linalg.norm(T_b[:3, 3]), atol=1e-5)
    assert not np.allclose(T_a[:3, :3], T_b[:3, :3], atol=1e-2)  # another rotation
