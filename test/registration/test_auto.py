"""``registration.method: auto``: learned first, FPFH + SC2-PCR only when learned is weak."""

import dataclasses

import numpy as np
import pytest
import torch
from test_registrator import sim_pair  # noqa: F401  (module fixture)

from integer_ros.config import (
    RegisterNodeConfig,
    RegistrationConfig,
    RegistratorConfig,
    load_config,
)
from integer_ros.errors import ConfigError
from integer_ros.geometry import transform_errors
from integer_ros.registration.auto import choice_of, fpfh_wins, is_weak, keeps_fpfh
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
    assert source.fine is None and np.isnan(result.choice_overlap)  # no choice was made


@pytest.fixture
def random_checkpoint(tmp_path):
    from integer_ros.config import ModelConfig
    from integer_ros.model.backbone import ResUNet
    from integer_ros.model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    mcfg = ModelConfig(channels=(8, 8, 16, 16), tr_channels=(8, 8, 8, 16))
    return save_checkpoint(tmp_path / "w.pt", ResUNet(mcfg), mcfg)


@pytest.mark.parametrize("voxel", [0.15, 0.0])  # the node's choice by the points, the CLI's
def test_weak_learned_result_takes_the_fpfh_pose(sim_pair, random_checkpoint, voxel):  # noqa: F811
    src, tgt, T_gt = sim_pair
    # random weights, the scans as given: their learned pose is far off on this pair
    reg = Registrator(auto_cfg(f"model.checkpoint={random_checkpoint}", "data.level=false",
                               f"registration.auto_score_voxel={voxel}"))
    source, target = reg.describe(src), reg.describe(tgt)
    learned = reg._register_checked(source, target)  # what random weights give alone
    result = reg.register_features(source, target)
    assert result.path == "fpfh" and result.method == "fpfh+sc2pcr"
    assert source.fallback is not None and source.fallback.kind == "fpfh"
    rre, rte = transform_errors(result.T_target_source, T_gt)
    assert rre < 1.0 and rte < 0.3, (rre, rte)
    # the learned pose was worse, and auto says by how much (the other path's overlap)
    assert transform_errors(learned.T_target_source, T_gt)[1] > 1.0
    margin = reg.cfg.registration.auto_switch_margin
    assert result.choice_overlap > result.fallback_overlap + margin
    if voxel > 0:  # the choice scores the scans' points at auto_score_voxel, kept on the scans
        assert source.fine is not None and len(source.fine) < len(source.points)
        assert len(np.unique(np.floor(source.fine / voxel), axis=0)) == len(source.fine)
    else:  # by the keypoints: the choice's overlaps are the keypoint overlaps
        assert source.fine is None
        assert result.choice_overlap == result.overlap
    assert result.timings_ms["total"] >= result.timings_ms["auto_fallback"] > 0
    # the next pair reuses the FPFH description kept on the scan
    kept = source.fallback
    reg.register_features(source, target)
    assert source.fallback is kept


def _result(converged=True, inliers=200, overlap=0.6, choice=None, constrained=True):
    return RegistrationResult(np.eye(4), converged, inliers, 0.1, 1000, "m",
                              overlap=overlap,
                              choice_overlap=overlap if choice is None else choice,
                              constrained=constrained)


def test_weakness_and_choice_follow_the_pose_free_score():
    r = RegistrationConfig(method="auto", auto_min_inliers=100, auto_min_overlap=0.4,
                           auto_switch_margin=0.02)
    assert not is_weak(_result(), r)
    assert is_weak(_result(converged=False, constrained=False), r)  # a degenerate scene
    assert is_weak(_result(inliers=99), r)
    # below min_inliers (not converged) but above auto's own floor, overlapping: not weak
    floor = dataclasses.replace(r, auto_min_inliers=5)
    assert not is_weak(_result(converged=False, inliers=8), floor)
    assert is_weak(_result(converged=False, inliers=4), floor)
    assert is_weak(_result(overlap=0.39), r)
    assert is_weak(_result(overlap=float("nan")), r)
    assert fpfh_wins(_result(overlap=0.3), _result(overlap=0.33), 0.02)
    assert not fpfh_wins(_result(overlap=0.3), _result(overlap=0.31), 0.02)
    assert fpfh_wins(_result(converged=False, overlap=0.3), _result(overlap=0.31), 0.02)
    assert not fpfh_wins(_result(overlap=0.5), _result(converged=False, overlap=0.9), 1.0)
    # the choice reads the fine score, not the keypoint overlap that judged weakness
    assert fpfh_wins(_result(overlap=0.5, choice=0.2), _result(overlap=0.3, choice=0.4), 0.02)
    assert not fpfh_wins(_result(overlap=0.3, choice=0.4), _result(overlap=0.5, choice=0.2),
                         0.02)


def test_confirming_keypoints_keep_a_learned_pose_that_lands_more_keypoints():
    # a far car pair: the wrong FPFH pose lands more of the points, fewer of the keypoints
    learned, fpfh = _result(overlap=0.30, choice=0.04), _result(overlap=0.25, choice=0.08)
    assert fpfh_wins(learned, fpfh, 0.02)
    assert not fpfh_wins(learned, fpfh, 0.02, "points+keypoints")
    # where both scores agree FPFH's pose still wins, and a keypoint tie keeps learned
    assert fpfh_wins(_result(overlap=0.20, choice=0.04), fpfh, 0.02, "points+keypoints")
    assert not fpfh_wins(_result(overlap=0.25, choice=0.04), fpfh, 0.02,
                         "points+keypoints")
    r = RegistrationConfig(method="auto", auto_min_overlap=0.5, auto_score_voxel=0.15)
    assert keeps_fpfh(learned, fpfh, dataclasses.replace(r, auto_confirm_keypoints=False))
    confirmed = dataclasses.replace(r, auto_confirm_keypoints=True)
    assert choice_of(confirmed) == "points+keypoints"
    assert not keeps_fpfh(learned, fpfh, confirmed)
    assert keeps_fpfh(learned, fpfh, confirmed, choice="points")  # replayed otherwise
    with pytest.raises(ValueError, match="choice"):
        keeps_fpfh(learned, fpfh, r, choice="inliers")


def test_keeps_fpfh_replays_the_decision_for_other_thresholds_and_choices():
    learned, fpfh = _result(overlap=0.45, choice=0.2), _result(overlap=0.44, choice=0.4)
    r = RegistrationConfig(method="auto", auto_min_inliers=100, auto_min_overlap=0.5,
                           auto_score_voxel=0.15, auto_confirm_keypoints=False)
    assert keeps_fpfh(learned, fpfh, r)  # weak, and FPFH's points overlap more
    assert not keeps_fpfh(learned, fpfh, r, choice="keypoints")  # keypoints: a tie
    assert choice_of(dataclasses.replace(r, auto_score_voxel=0)) == "keypoints"
    assert not keeps_fpfh(learned, fpfh, dataclasses.replace(r, auto_min_overlap=0.4))


def test_auto_keys_are_validated():
    with pytest.raises(ConfigError, match="auto_min_overlap"):
        auto_cfg("registration.auto_min_overlap=1.5")
    with pytest.raises(ConfigError, match="auto_score_voxel"):
        auto_cfg("registration.auto_score_voxel=-0.1")
    with pytest.raises(ConfigError, match="registration.method"):
        auto_cfg("registration.method=automatic")


def _clutter(rng, objects=120):
    """Ground and posts of 0.1-0.4 m radius over 24 x 24 m: the clutter of a yard."""
    parts = [np.c_[rng.uniform(-12, 12, (20000, 2)), rng.normal(0, 0.02, 20000)]]
    for _ in range(objects):
        c, r, h = rng.uniform(-12, 12, 2), rng.uniform(0.1, 0.4), rng.uniform(0.5, 3.0)
        a, z = rng.uniform(0, 2 * np.pi, 600), rng.uniform(0, h, 600)
        parts.append(np.c_[c[0] + r * np.cos(a), c[1] + r * np.sin(a), z])
    return np.concatenate(parts)


def test_the_choice_score_tells_a_turned_pose_from_the_right_one_better_in_clutter():
    from integer_ros.geometry import rotation_about_axis
    from integer_ros.model.sparse.tensor import voxelize_fast
    from integer_ros.registration.overlap import overlap_scorer

    rng = np.random.default_rng(0)
    scene = _clutter(rng)
    src = scene + rng.normal(0, 0.02, scene.shape)
    tgt = scene + rng.normal(0, 0.02, scene.shape)
    turned = np.eye(4)
    turned[:3, :3] = rotation_about_axis(np.array([0.0, 0.0, 1.0]), np.deg2rad(40))
    r = RegisterNodeConfig().registration  # the node chooses by the points
    assert r.auto_score_voxel > 0

    def share_of_right(voxel, radius):  # the turned pose's score over the right one's
        def thin(p):
            return p[voxelize_fast(p, voxel)[1]]
        score = overlap_scorer(thin(src), thin(tgt), radius, r.overlap_height)
        return score(turned) / score(np.eye(4))

    keypoints = share_of_right(0.5, RegistratorConfig().sc2pcr.inlier_threshold)
    fine = share_of_right(r.auto_score_voxel, r.auto_score_voxel)
    assert fine < 0.5 * keypoints, (fine, keypoints)
