"""The Registrator facade: learned and classical paths, failures as results, hot reload."""

import numpy as np
import pytest
import torch

from integer_ros.config import RegistratorConfig, load_config
from integer_ros.errors import CheckpointError
from integer_ros.geometry import invert, transform_errors
from integer_ros.registration.registrator import RegistrationResult, Registrator


@pytest.fixture(scope="module")
def sim_pair():
    """Two simulated HDL-32 scans 3 frames apart on a procedural drive, with ground truth."""
    from integer_ros.sim import iter_scans, load_sim_config

    cfg = load_sim_config(None, ["trajectory.source=procedural", "trajectory.frames=4",
                                 "sensor.preset=hdl32", "seed=5"])
    scans = {i: (T, pts[:, :3].copy()) for i, T, pts in iter_scans(cfg, range(0, 4, 3))}
    (T0, p0), (T3, p3) = scans[0], scans[3]
    return p3, p0, invert(T0) @ T3  # source, target, T_target_source


def small_cfg(*overrides):
    return load_config(RegistratorConfig, overrides=["matching.num_samples=1500",
                                                     "model.num_threads=1", *overrides])


def test_fpfh_path_registers_a_simulated_pair(sim_pair):
    src, tgt, T_gt = sim_pair
    result = Registrator(small_cfg("registration.method=fpfh")).register(src, tgt)
    assert isinstance(result, RegistrationResult) and result.method == "fpfh+sc2pcr"
    rre, rte = transform_errors(result.T_target_source, T_gt)
    assert result.converged and rte < 0.3 and rre < 1.0, (rre, rte)
    assert {"features_source", "matching", "sc2pcr", "total"} <= set(result.timings_ms)


def test_learned_without_weights_falls_back_to_fpfh():
    reg = Registrator(small_cfg("model.checkpoint=none"))
    assert reg.method == "fpfh" and reg.model is None


def test_too_few_points_is_a_failed_result_not_an_exception():
    reg = Registrator(small_cfg("registration.method=fpfh"))
    pts = np.array([[5.0, 0, 0], [6.0, 0, 0]], dtype=np.float32)
    result = reg.register(pts, pts)
    assert not result.converged and result.num_inliers == 0
    assert np.array_equal(result.T_target_source, np.eye(4))


@pytest.fixture
def random_checkpoint(tmp_path):
    from integer_ros.config import ModelConfig
    from integer_ros.model.backbone import ResUNet
    from integer_ros.model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    mcfg = ModelConfig(channels=(8, 8, 16, 16), tr_channels=(8, 8, 8, 16))
    return save_checkpoint(tmp_path / "w.pt", ResUNet(mcfg), mcfg)


def test_learned_path_runs_and_reload_keeps_weights_on_a_corrupt_file(
        random_checkpoint, sim_pair, tmp_path):
    src, tgt, _ = sim_pair
    # the scan as given (data.level describes it levelled: test_level.py)
    reg = Registrator(small_cfg(f"model.checkpoint={random_checkpoint}",
                                "registration.method=learned", "data.level=false"))
    assert reg.method == "learned" and reg.model_id
    scan = reg.describe(src)
    assert scan.kind == "learned" and scan.feats.shape == (len(scan.sample), 32)
    assert len(scan.keypoints) > len(scan.sample) == 1500
    assert torch.allclose(scan.feats.norm(dim=1), torch.ones(len(scan.feats)), atol=1e-4)
    # only the sample's features are computed: those of the full forward at the sample
    from integer_ros.model.backbone import extract_features

    kp, every = extract_features(reg.model, scan.points, reg.cfg.data.voxel_size)
    assert np.array_equal(kp, scan.keypoints)
    torch.testing.assert_close(scan.feats, every[torch.as_tensor(scan.sample)],
                               rtol=1e-5, atol=1e-6)
    result = reg.register_features(scan, reg.describe(tgt))
    assert result.method == "learned+sc2pcr" and result.T_target_source.shape == (4, 4)
    old_id = reg.model_id
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError):
        reg.load_weights(bad)
    assert reg.model_id == old_id and reg.is_current(scan)


def plain_overlap(reg, src, tgt, res):
    from integer_ros.registration.overlap import overlap

    return overlap(reg.describe(src).keypoints, reg.describe(tgt).keypoints,
                   res.T_target_source, 0.6)


def test_overlap_tells_the_right_pose_from_a_turned_one(sim_pair):
    from integer_ros.geometry import yaw_rotation
    from integer_ros.registration.overlap import above_ground, overlap

    src, tgt, T_gt = sim_pair
    wrong = T_gt.copy()
    wrong[:3, :3] = yaw_rotation(np.radians(60.0)) @ T_gt[:3, :3]
    assert overlap(src, tgt, T_gt, 0.6) > 0.6
    assert overlap(src, tgt, wrong, 0.6) < 0.3
    assert 0.2 < above_ground(src, 0.7).mean() < 0.9  # the road is not counted
    assert overlap(src[:0], tgt, T_gt, 0.6) == 0.0


def test_yaw_priors_register_a_pair_the_student_fails_turned_by_120_deg(sim_pair):
    """The shipped student is not rotation invariant: a source turned by 120 deg fails
    alone and is registered once the yaw priors turn it back (yaw_priors.py)."""
    from integer_ros.geometry import yaw_rotation

    src, tgt, T_gt = sim_pair
    R = yaw_rotation(np.radians(120.0))
    src_turned = (src @ R.T).astype(np.float32)
    T_turned = np.eye(4)
    T_turned[:3, :3] = R
    T_gt_turned = T_gt @ invert(T_turned)  # T_target_turnedsource
    alone = "registration.pose_alternatives=0"  # the yaw priors alone, no runner-up poses
    plain = Registrator(small_cfg("registration.method=learned", alone)).register(src_turned,
                                                                                 tgt)
    rre0, _ = transform_errors(plain.T_target_source, T_gt_turned)
    assert rre0 > 10.0 and plain.yaw_prior_deg == 0.0, rre0
    reg = Registrator(small_cfg("registration.method=learned", alone,
                                "registration.yaw_priors_deg=[120, 240, 360]"))
    result = reg.register(src_turned, tgt)
    rre, rte = transform_errors(result.T_target_source, T_gt_turned)
    assert result.yaw_prior_deg == 240.0, result
    assert result.overlap > plain_overlap(reg, src_turned, tgt, plain) + 0.05
    assert rre < 1.0 and rte < 0.3, (rre, rte)
    assert result.timings_ms["yaw_priors"] > 0
    assert result.timings_ms["total"] >= result.timings_ms["yaw_priors"]


def test_yaw_priors_leave_a_confident_result_alone(sim_pair):
    src, tgt, T_gt = sim_pair
    reg = Registrator(small_cfg("registration.yaw_priors_deg=[180]"))
    result = reg.register(src, tgt)
    rre, rte = transform_errors(result.T_target_source, T_gt)
    assert result.converged and rre < 1.0 and rte < 0.3, (rre, rte)
    assert result.overlap >= 0.5 and "overlap" in result.timings_ms
    assert result.yaw_prior_deg == 0.0 and "yaw_priors" not in result.timings_ms


def test_pose_alternatives_alone_run_the_overlap_check_and_keep_a_right_pose(sim_pair):
    src, tgt, T_gt = sim_pair
    reg = Registrator(small_cfg("registration.pose_alternatives=3"))
    result = reg.register(src, tgt)
    rre, rte = transform_errors(result.T_target_source, T_gt)
    assert rre < 1.0 and rte < 0.3, (rre, rte)
    assert result.overlap == result.first_overlap >= 0.5  # confident: nothing replaced
    assert result.alternative == 0 and result.yaw_prior_deg == 0.0
    d = result.to_dict()
    assert "alternatives" not in d and d["first_overlap"] == result.first_overlap
    for bad in ("-1", "129"):
        with pytest.raises(Exception, match="pose_alternatives"):
            small_cfg(f"registration.pose_alternatives={bad}")


def _thread_recorder(reg):
    """Records the thread each of ``reg``'s describes runs on."""
    import threading

    names, describe = [], reg.describe

    def recorded(points):
        names.append(threading.current_thread().name)
        return describe(points)

    reg.describe = recorded
    return names


def test_a_pair_described_on_two_threads_registers_as_one_described_in_turn(sim_pair):
    src, tgt, T_gt = sim_pair
    common = ("model.checkpoint=coarse50", "data.voxel_size=0.5", "registration.method=learned")
    in_turn = Registrator(small_cfg(*common, "model.parallel_pair=false"))
    names_turn = _thread_recorder(in_turn)
    expected = in_turn.register(src, tgt)
    parallel = Registrator(small_cfg(*common))
    names = _thread_recorder(parallel)
    got = parallel.register(src, tgt)
    assert names_turn == ["MainThread", "MainThread"]
    assert sorted(n.split("_")[0] for n in names) == ["MainThread", "describe-pair"]
    np.testing.assert_array_equal(got.T_target_source, expected.T_target_source)
    assert got.num_inliers == expected.num_inliers and got.converged
    # the call's wall time: both describes overlap, so not the stages' sum
    assert got.timings_ms["total"] >= got.timings_ms["matching"] + got.timings_ms["sc2pcr"]
    rre, rte = transform_errors(got.T_target_source, T_gt)
    assert rte < 0.5 and rre < 1.0, (rre, rte)
    a, b = parallel.describe_pair(src, tgt)
    torch.testing.assert_close(a.feats, in_turn.describe(src).feats, rtol=0, atol=0)
    assert a.constraint is not None and b.constraint is not None  # measured in their threads
    # a bad scan raises its own error once the other thread is done; the pair pool goes on
    with pytest.raises(ValueError):
        parallel.register(np.zeros((10, 2), np.float32), tgt)
    assert parallel.register(src, tgt).num_inliers == expected.num_inliers


def test_a_pair_is_described_in_turn_at_two_torch_threads(sim_pair):
    src, tgt, _ = sim_pair
    saved = torch.get_num_threads()
    try:
        reg = Registrator(small_cfg("model.checkpoint=coarse50", "data.voxel_size=0.5",
                                    "model.num_threads=2"))
        names = _thread_recorder(reg)
        reg.register(src, tgt)
        assert names == ["MainThread", "MainThread"]
    finally:
        torch.set_num_threads(saved)


def test_the_constraint_ratio_is_measured_once_when_two_threads_read_it(sim_pair, monkeypatch):
    import threading
    import time

    from integer_ros.registration import degeneracy

    src, _, _ = sim_pair
    scan = Registrator(small_cfg("registration.method=fpfh")).describe(src)
    calls, measure = [], degeneracy.constraint_ratio

    def counted(*args, **kwargs):
        calls.append(threading.current_thread().name)
        time.sleep(0.2)  # the other reader arrives meanwhile
        return measure(*args, **kwargs)

    monkeypatch.setattr(degeneracy, "constraint_ratio", counted)
    values = []
    readers = [threading.Thread(target=lambda: values.append(scan.constraint_ratio))
               for _ in range(2)]
    for r in readers:
        r.start()
    for r in readers:
        r.join()
    assert len(calls) == 1 and len(values) == 2 and values[0] == values[1] > 0
    assert scan.timings_ms["degeneracy"] > 0


_LAZY_PROBE = """
import sys
import numpy as np
from numba.core.registry import CPUDispatcher
from integer_ros.config import RegisterNodeConfig, load_config
from integer_ros.io.bag import iter_scans
from integer_ros.registration.registrator import Registrator

def signatures():
    return {f"{name}.{k}": set(map(str, v.signatures))
            for name, mod in list(sys.modules.items()) if name.startswith("integer_ros")
            for k, v in list(vars(mod).items()) if isinstance(v, CPUDispatcher)}

reg = Registrator(load_config(RegisterNodeConfig))
reg.warm_up()
before = signatures()
scans = [c.points[:, :3].astype(np.float32) for _, c in zip(range(3), iter_scans(sys.argv[1]))]
rows = [np.c_[p, np.zeros(len(p), np.float32)][:, :3] for p in scans]  # strided x, y, z
prev = None
for points in scans + rows:
    feats = reg.describe(points)
    _ = feats.constraint_ratio
    if prev is not None:
        reg.register_features(feats, prev)
    prev = feats
after = signatures()
lazy = sorted(f"{k} {sorted(after[k] - before.get(k, set()))}" for k in after
              if after[k] - before.get(k, set()))
print(len(after), "dispatchers;", "; ".join(lazy) if lazy else "none compiled after warm_up")
"""


def test_warm_up_compiles_every_kernel_a_scan_needs():
    """After Registrator.warm_up, describing real scans (contiguous rows and the strided
    x, y, z view of wider rows), their degeneracy check and their registration compile
    nothing more: the register node's first scan pays no compilation (~0.2 s a kernel).
    A fresh process, so that no other test has compiled a kernel first."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    bag = Path(__file__).resolve().parents[2] / "bags" / "sample_hdl64"
    res = subprocess.run([sys.executable, "-c", _LAZY_PROBE, str(bag)], capture_output=True,
                         text=True, timeout=600, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-3000:]
    line = res.stdout.strip().splitlines()[-1]
    assert line.endswith("none compiled after warm_up"), line
    assert int(line.split()[0]) > 20  # the probe saw the package's kernels
