"""The verbs that only the README showed: align --json, convert-kitti --voxel, demo,
realism, Ctrl-C (exit 130) and a device that is not there (exit 2)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from synthetic_street import street_scene

from integer_ros.cli.main import main
from integer_ros.geometry import make_transform, transform_errors, transform_points, yaw_rotation

ROOT = Path(__file__).resolve().parents[2]
QUICK = ["--set", "matching.num_samples=800", "--set", "model.num_threads=1"]


def test_align_json_is_the_result_with_the_true_pose(tmp_path, capsys):
    rng = np.random.default_rng(5)
    world = street_scene(rng)
    src = world[np.linalg.norm(world, axis=1) < 35].astype(np.float32)
    T_gt = make_transform(yaw_rotation(np.radians(10.0)), [2.0, 0.5, 0.0])
    tgt = transform_points(T_gt, src).astype(np.float32)
    np.save(tmp_path / "src.npy", src)
    np.save(tmp_path / "tgt.npy", tgt)
    rc = main(["align", str(tmp_path / "src.npy"), str(tmp_path / "tgt.npy"), "--json",
               "--method", "fpfh", *QUICK])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)  # the whole of stdout is one JSON document
    assert out["source"] == str(tmp_path / "src.npy") and out["target"] == str(tmp_path / "tgt.npy")
    assert out["method"].startswith("fpfh") and out["converged"] is True
    assert out["num_inliers"] > 30 and 0 < out["inlier_ratio"] <= 1
    T = np.asarray(out["T_target_source"])
    assert T.shape == (4, 4)
    rre, rte = transform_errors(T, T_gt)
    assert rte < 0.1 and rre < 0.5, (rre, rte)


def test_convert_kitti_voxel_keeps_one_real_point_per_voxel(kitti_sequence, tmp_path, capsys):
    from integer_ros.io.bag import iter_scans

    seq = kitti_sequence(n_frames=3, n_points=3000)
    assert main(["convert-kitti", str(seq.path), str(tmp_path / "full"), "--quiet"]) == 0
    assert main(["convert-kitti", str(seq.path), str(tmp_path / "thin"), "--voxel", "1.0",
                 "--quiet"]) == 0
    full, thin = list(iter_scans(tmp_path / "full")), list(iter_scans(tmp_path / "thin"))
    assert len(full) == len(thin) == 3
    for scan, a, b in zip(seq.scans, full, thin):
        assert len(a) == len(scan)
        cells = np.floor(b.points / 1.0).astype(np.int64)
        assert len(np.unique(cells, axis=0)) == len(b) == len(np.unique(
            np.floor(scan[:, :3] / 1.0).astype(np.int64), axis=0))  # one per occupied voxel
        assert len(b) < len(a)
        real = {tuple(p) for p in a.points.tolist()}
        assert all(tuple(p) in real for p in b.points.tolist())  # real points, not centres
        assert b.stamp_ns == a.stamp_ns


def test_realism_compares_two_kitti_folders(kitti_sequence, tmp_path, capsys):
    sim = kitti_sequence(n_frames=3, n_points=2000, name="sim")
    real = kitti_sequence(n_frames=3, n_points=2000, name="real", seed=1)
    rc = main(["realism", str(sim.path), "--real", str(real.path / "velodyne"), "--out",
               str(tmp_path / "r"), "--max-scans", "2"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert f"wrote {tmp_path / 'r' / 'realism.png'}" in printed
    report = json.loads((tmp_path / "r" / "realism.json").read_text())
    assert report and (tmp_path / "r" / "realism.png").stat().st_size > 0
    assert main(["realism", str(tmp_path / "missing"), "--real", str(real.path)]) == 2
    assert "no folder" in capsys.readouterr().err


@pytest.fixture
def short_bag(kitti_sequence, tmp_path):
    """10 synthetic scans 0.8 m apart: pairs in the [5, 10) m bin only."""
    from integer_ros.io.bag import convert_kitti

    seq = kitti_sequence(n_frames=10, n_points=1500)
    convert_kitti(seq.path, tmp_path / "bag")
    return tmp_path / "bag"


def test_demo_offline_prints_the_table_and_writes_results(short_bag, tmp_path, capsys,
                                                          monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc = main(["demo", "--bag", str(short_bag), "--no-live", "--max-pairs-per-bin", "2",
               "--out", str(tmp_path / "results")])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "== offline evaluation of" in printed and "[5,10)" in printed
    assert "live replay" not in printed  # --no-live
    summary = json.loads((tmp_path / "results" / "latest" / "summary.json").read_text())
    assert summary["pairs"] == 2 or summary.get("pairs_per_method") == 2
    assert main(["demo", "--bag", str(tmp_path / "nope"), "--no-live"]) == 2
    assert "sample bag not found" in capsys.readouterr().err


def test_ctrl_c_exits_130_without_a_traceback(tmp_path):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "integer_ros", "evaluate",
                             str(ROOT / "bags" / "sample_hdl64"), "--out", str(tmp_path),
                             "--set", "model.num_threads=1"], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            # a suite started in the background inherits SIGINT ignored;
                            # the command at a terminal has it at its default
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 300
        # the results folder's config.yaml is written just before the first registration
        while not list(tmp_path.glob("evaluate_*/config.yaml")):
            assert proc.poll() is None, proc.communicate()[1][-2000:]
            assert time.monotonic() < deadline, "evaluate never started registering"
            time.sleep(0.2)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in err


def test_resolve_device_refuses_cuda_without_cuda(tmp_path, capsys):
    import torch

    from integer_ros.config import resolve_device
    from integer_ros.errors import ConfigError

    if torch.cuda.is_available():
        pytest.skip("CUDA is present: the refusal cannot be seen here")
    for name in ("cuda", "cuda:0", "cuda:1"):
        with pytest.raises(ConfigError, match="CUDA is not available"):
            resolve_device(name)
    assert resolve_device("auto") == torch.device("cpu") == resolve_device("cpu")
    np.save(tmp_path / "a.npy", np.zeros((10, 3), np.float32))
    rc = main(["align", str(tmp_path / "a.npy"), str(tmp_path / "a.npy"), "--device", "cuda"])
    err = capsys.readouterr().err
    assert rc == 2 and "CUDA is not available" in err and "Traceback" not in err
