"""``registration.method: auto``: learned first, FPFH + SC2-PCR only when learned is weak."""

import numpy as np
import pytest
import torch
from test_registrator import sim_pair  # noqa: F401  (module fixture)

from integer_ros.config import RegistrationConfig, RegistratorConfig, load_config
from integer_ros.errors import ConfigError
from integer_ros.geometry import transform_errors
from integer_ros.registration.auto import fpfh_wins, is_weak
from integer_ros.registration.registrator import RegistrationResult, Registrator


def auto_cfg(*overrides):
    return load_config(RegistratorConfig, overrides=[
        "registration.method=auto", "matching.num_samples=1500", "model.num_threads=1",
        *overrides])


def test_confident_learned_result_keeps_learned_and_runs_no_fpfh(sim_pair):  # noqa: F811
    src, tgt, T_gt = sim_pair
    reg = Registrator(auto_cfg("model.checkpoint=default"))
    assert reg.method == "auto" and reg.model is not None
    source, target = reg.describe(src), reg.describe(tgt)
    result = reg.register_features(source, target)
    assert result.path == "learned" and result.method == "learned+sc2pcr"
    assert result.converged and result.overlap >= reg.cfg.registration.auto_min_overlap
    # FPFH never ran: no classical description was made, no fallback timing
    assert source.fallback is None and target.fallback is None
    assert "auto_fallback" not in result.timings_ms and "auto_score" in result.timings_ms
    rre, rte = transform_errors(result.T_target_source, T_gt)
    assert rre < 2.0 and rte < 0.5, (rre, rte)
    assert np.isnan(result.fallback_overlap) and result.to_dict()["path"] == "learned"


@pytest.fixture
def random_checkpoint(tmp_path):
    from integer_ros.config import ModelConfig
    from integer_ros.model.backbone import ResUNet
    from integer_ros.model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    mcfg = ModelConfig(channels=(8, 8, 16, 16), tr_channels=(8, 8, 8, 16))
    return save_checkpoint(tmp_path / "w.pt", ResUNet(mcfg), mcfg)


def test_weak_learned_result_takes_the_fpfh_pose(sim_pair, random_checkpoint):  # noqa: F811
    src, tgt, T_gt = sim_pair
    # random weights, the scans as given: their learned pose is far off on this pair
    reg = Registrator(auto_cfg(f"model.checkpoint={random_checkpoint}", "data.level=false"))
    source, target = reg.describe(src), reg.describe(tgt)
    learned = reg._register_checked(source, target)  # what random weights give alone
    result = reg.register_features(source, target)
    assert result.path == "fpfh" and result.method == "fpfh+sc2pcr"
    assert source.fallback is not None and source.fallback.kind == "fpfh"
    rre, rte = transform_errors(result.T_target_source, T_gt)
    assert rre < 1.0 and rte < 0.3, (rre, rte)
    # the learned pose was worse, and auto says by how much (the other path's overlap)
    assert transform_errors(learned.T_target_source, T_gt)[1] > 1.0
    assert result.overlap > result.fallback_overlap + reg.cfg.registration.auto_switch_margin
    assert result.timings_ms["total"] >= result.timings_ms["auto_fallback"] > 0
    # the next pair reuses the FPFH description kept on the scan
    kept = source.fallback
    reg.register_features(source, target)
    assert source.fallback is kept


def _result(converged=True, inliers=200, overlap=0.6):
    return RegistrationResult(np.eye(4), converged, inliers, 0.1, 1000, "m",
                              overlap=overlap)


def test_weakness_and_choice_follow_the_pose_free_score():
    r = RegistrationConfig(method="auto", auto_min_inliers=100, auto_min_overlap=0.4,
                           auto_switch_margin=0.02)
    assert not is_weak(_result(), r)
    assert is_weak(_result(converged=False), r)
    assert is_weak(_result(inliers=99), r)
    assert is_weak(_result(overlap=0.39), r)
    assert is_weak(_result(overlap=float("nan")), r)
    assert fpfh_wins(_result(overlap=0.3), _result(overlap=0.33), 0.02)
    assert not fpfh_wins(_result(overlap=0.3), _result(overlap=0.31), 0.02)
    assert fpfh_wins(_result(converged=False, overlap=0.3), _result(overlap=0.31), 0.02)
    assert not fpfh_wins(_result(overlap=0.5), _result(converged=False, overlap=0.9), 1.0)


def test_auto_keys_are_validated():
    with pytest.raises(ConfigError, match="auto_min_overlap"):
        auto_cfg("registration.auto_min_overlap=1.5")
    with pytest.raises(ConfigError, match="registration.method"):
        auto_cfg("registration.method=automatic")
