"""Simulator: determinism, KITTI layout and conventions, sensor presets, config errors.

Sequences are a few frames long and mostly procedural, so the file runs in well under a
minute; the checks that need the real KITTI trajectories skip when shared/data is absent.
"""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from integer_ros.config import from_dict
from integer_ros.errors import ConfigError, SimulationError
from integer_ros.geometry import invert
from integer_ros.sim import scene as scene_mod
from integer_ros.sim.config import SimConfig, default_poses_dir, load_sim_config
from integer_ros.sim.realism import compare, estimate_rings, load_bin, scan_statistics
from integer_ros.sim.sequence import simulate_sequence
from integer_ros.sim.trajectory import build_trajectory, read_calib_tr, read_kitti_poses

HAVE_KITTI = (default_poses_dir() / "poses" / "00.txt").is_file()
needs_kitti = pytest.mark.skipif(not HAVE_KITTI, reason="shared/data/kitti_gt_poses absent")


def procedural(frames: int = 3, **over) -> SimConfig:
    """A short procedural drive; ``over`` are dotted overrides."""
    items = ["trajectory.source=procedural", f"trajectory.frames={frames}",
             "scene.path_margin=80"] + [f"{k}={v}" for k, v in over.items()]
    return load_sim_config(None, items)


@pytest.fixture(scope="module")
def hdl64_seq(tmp_path_factory):
    """One 3-frame HDL-64 sequence shared by several tests."""
    cfg = procedural(3)
    out = tmp_path_factory.mktemp("hdl64")
    info = simulate_sequence(cfg, out)
    return cfg, out, info


def _bins(folder) -> list[bytes]:
    return [p.read_bytes() for p in sorted((folder / "velodyne").glob("*.bin"))]


def test_same_seed_gives_identical_bytes(hdl64_seq, tmp_path):
    cfg, out, _info = hdl64_seq
    scene_mod._CACHE.clear()  # rebuild the scene too, not only the scans
    simulate_sequence(cfg, tmp_path / "again")
    assert _bins(out) == _bins(tmp_path / "again")
    for name in ("poses.txt", "calib.txt", "times.txt"):
        assert (out / name).read_bytes() == (tmp_path / "again" / name).read_bytes()


def test_other_seed_gives_other_scans(hdl64_seq, tmp_path):
    cfg, out, _info = hdl64_seq
    other = procedural(3, seed=cfg.seed + 1)
    simulate_sequence(other, tmp_path / "other")
    assert _bins(out)[0] != _bins(tmp_path / "other")[0]


def test_kitti_layout_and_conventions(hdl64_seq):
    cfg, out, info = hdl64_seq
    assert info["frames"] == 3
    assert [p.name for p in sorted((out / "velodyne").iterdir())] == \
        ["000000.bin", "000001.bin", "000002.bin"]
    times = np.loadtxt(out / "times.txt")
    np.testing.assert_allclose(times, [0.0, 0.1, 0.2], atol=1e-9)
    calib = (out / "calib.txt").read_text().splitlines()
    assert [line.split(":")[0] for line in calib] == ["P0", "P1", "P2", "P3", "Tr"]
    T_cam = read_kitti_poses(out / "poses.txt")
    np.testing.assert_array_equal(T_cam[0], np.eye(4))
    Tr = read_calib_tr(out / "calib.txt")
    T_velo = invert(Tr) @ T_cam @ Tr  # back to the LiDAR frame, as readers do
    traj = build_trajectory(cfg).poses
    expected = invert(traj[0]) @ traj
    np.testing.assert_allclose(T_velo, expected, atol=1e-6)
    scan = load_bin(out / "velodyne" / "000000.bin")
    assert scan.dtype == np.float32 and scan.shape[1] == 4
    assert 0.0 <= scan[:, 3].min() and scan[:, 3].max() <= 1.0


def test_hdl64_scan_is_kitti_sized(hdl64_seq):
    _cfg, out, _info = hdl64_seq
    scan = load_bin(out / "velodyne" / "000001.bin")
    assert 60_000 <= len(scan) <= 140_000
    r = np.linalg.norm(scan[:, :3], axis=1)
    assert r.min() >= 2.4 and r.max() <= 120.5
    stats = scan_statistics(scan)
    assert stats["num_rings"] == 64
    assert 0.3 < stats["ground_fraction"] < 0.8


@pytest.mark.parametrize("preset,beams", [("hdl32", 32), ("vlp16", 16)])
def test_smaller_sensors_have_fewer_rings(tmp_path, preset, beams):
    cfg = procedural(1, **{"sensor.preset": preset})
    simulate_sequence(cfg, tmp_path / preset)
    scan = load_bin(tmp_path / preset / "velodyne" / "000000.bin")
    assert estimate_rings(scan).max() + 1 == beams
    assert len(scan) < 70_000


def test_custom_sensor(tmp_path):
    cfg = procedural(1, **{"sensor.preset": "custom", "sensor.elevations_deg": "[-5, -10, 0]",
                           "sensor.azimuth_steps": 360, "sensor.max_range": 50})
    simulate_sequence(cfg, tmp_path / "c")
    scan = load_bin(tmp_path / "c" / "velodyne" / "000000.bin")
    assert 0 < len(scan) <= 3 * 360 and np.linalg.norm(scan[:, :3], axis=1).max() <= 50.5


def test_refuses_to_overwrite_without_force(hdl64_seq, tmp_path):
    cfg, out, _info = hdl64_seq
    with pytest.raises(SimulationError, match="not empty"):
        simulate_sequence(cfg, out)
    target = tmp_path / "seq"
    simulate_sequence(procedural(2), target)
    (target / "velodyne" / "000009.bin").write_bytes(b"stale")
    keep = target / "notes.txt"
    keep.write_text("mine")
    simulate_sequence(procedural(2), target, force=True)
    assert sorted(p.name for p in (target / "velodyne").iterdir()) == \
        ["000000.bin", "000001.bin"]
    assert keep.read_text() == "mine"  # force removes only what the simulator wrote


def test_bad_config_keys_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="unknown config key"):
        load_sim_config(None, ["sensor.beams=64"])
    with pytest.raises(ConfigError, match="unknown config key"):
        from_dict(SimConfig, {"scene": {"tree_density": 1.0}})
    with pytest.raises(ConfigError, match="preset"):
        load_sim_config(None, ["sensor.preset=hdl128"])
    with pytest.raises(ConfigError, match="expected an integer"):
        load_sim_config(None, ["trajectory.frames=many"])
    yml = tmp_path / "bad.yaml"
    yml.write_text("trajectory:\n  source: kitti\n  frmaes: 10\n")
    with pytest.raises(ConfigError, match="frmaes"):
        load_sim_config(yml)


def test_shipped_yaml_configs_load():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "config"
    for name in ("sim_hdl64.yaml", "sim_hdl32.yaml", "sim_split.yaml"):
        cfg = load_sim_config(root / name)
        assert isinstance(cfg, SimConfig)
    assert load_sim_config(root / "sim_split.yaml").split.test == (8, 9, 10)


def test_realism_compare_rows(hdl64_seq):
    _cfg, out, _info = hdl64_seq
    scans = [load_bin(p) for p in sorted((out / "velodyne").glob("*.bin"))]
    rows = compare(scans[:2], scans[2:])
    metrics = {r["metric"]: r for r in rows}
    assert "points per scan" in metrics and "range 0-10 m" in metrics
    assert all(np.isfinite(r["sim"]) for r in rows if not r["metric"].startswith("NN"))


def test_cli_validates_before_running(tmp_path, capsys):
    from integer_ros.cli.sim import add_simulate_arguments, run_simulate

    parser = argparse.ArgumentParser()
    add_simulate_arguments(parser)
    args = parser.parse_args([str(tmp_path / "x"), "--trajectory", "kitti:abc"])
    assert run_simulate(args) == 2
    assert "kitti:NN" in capsys.readouterr().err
    args = parser.parse_args([str(tmp_path / "y"), "--trajectory", "procedural", "--frames",
                              "1", "--sensor", "vlp16", "--quiet", "--set",
                              "scene.path_margin=60"])
    assert run_simulate(args) == 0
    assert (tmp_path / "y" / "velodyne" / "000000.bin").is_file()


@needs_kitti
def test_kitti_trajectory_round_trips_ground_truth(tmp_path):
    cfg = load_sim_config(None, ["trajectory.sequence=4", "trajectory.frames=2",
                                 "scene.path_margin=60"])
    simulate_sequence(cfg, tmp_path / "k04")
    written = read_kitti_poses(tmp_path / "k04" / "poses.txt")
    truth = read_kitti_poses(default_poses_dir() / "poses" / "04.txt")[:2]
    np.testing.assert_allclose(written, truth, atol=2e-6)  # KITTI prints 7 digits


@needs_kitti
def test_split_recipe(tmp_path):
    from integer_ros.sim.split import make_split, sequence_config

    cfg = SimConfig()
    a, b = sequence_config(cfg, 8), sequence_config(cfg, 9)
    assert a.seed != b.seed and a.trajectory.sequence == 8
    result = make_split(tmp_path, cfg, sequences=[4], frames=1)
    assert (tmp_path / "sequences" / "04" / "velodyne" / "000000.bin").is_file()
    assert result["sets"]["test"] == ["08", "09", "10"]
    assert (tmp_path / "split.yaml").is_file()


def test_bench_scan_reports_timing():
    from integer_ros.sim.bench import bench_scan

    res = bench_scan(procedural(2), scans=2)
    assert res["rays"] == 64 * 2083
    # The budget is 0.3 s on 2 cores; allow slack for a busy CI machine.
    assert 0 < res["median_s"] < 1.5


def test_realism_report_files(hdl64_seq, tmp_path):
    import json

    from integer_ros.sim.realism_plot import write_realism_report

    _cfg, out, _info = hdl64_seq
    rows = write_realism_report(out, out / "velodyne", tmp_path / "r.png", tmp_path / "r.json",
                                max_scans=2)
    assert (tmp_path / "r.png").stat().st_size > 10_000
    report = json.loads((tmp_path / "r.json").read_text())
    assert len(report["rows"]) == len(rows)
    same = {r["metric"]: r["rel_diff"] for r in rows}
    assert abs(same["points per scan"]) < 1e-9  # a folder compared with itself


def test_procedural_drive_is_kitti_like():
    traj = build_trajectory(procedural(30))
    steps = np.linalg.norm(np.diff(traj.poses[:, :3, 3], axis=0), axis=1)
    assert 0.6 < steps.mean() < 1.4  # ~10 m/s at 10 Hz
    R = traj.poses[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-9)
    np.testing.assert_allclose(np.diff(traj.times), 0.1)


def test_project_kitti_reader_opens_simulated_sequence(hdl64_seq):
    from integer_ros.io.kitti import open_sequence

    cfg, out, _info = hdl64_seq
    seq = open_sequence(out)
    assert len(seq) == 3 and seq.poses is not None
    traj = build_trajectory(cfg).poses
    np.testing.assert_allclose(seq.poses, invert(traj[0]) @ traj, atol=1e-6)
    assert len(seq.read(0).points) > 60_000
