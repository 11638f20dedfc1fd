"""Degenerate geometry: not converged, or a correct pose; never a confident wrong pose."""

import numpy as np
import pytest
import torch

from integer_ros.config import RegistratorConfig, load_config
from integer_ros.geometry import transform_errors
from integer_ros.registration.registrator import Registrator

torch.set_num_threads(1)
RTE_OK_M, RRE_OK_DEG = 0.5, 2.0


def _noise(rng, n, sigma=0.01):
    return rng.normal(0, sigma, (n, 3))


def plane(rng, n=20000):
    return np.c_[rng.uniform(-40, 40, (n, 2)), np.full(n, -1.7)] + _noise(rng, n)


def grid_plane(rng, n=20000):
    """Noise-free and regular: every neighbourhood looks the same."""
    k = int(np.sqrt(n))
    g = np.stack(np.meshgrid(np.arange(k), np.arange(k)), -1).reshape(-1, 2) * 0.5 - k / 4
    return np.c_[g, np.full(len(g), -1.7)]


def corridor(rng, n=20000, sigma=0.01):
    """Two walls and a floor, 100 m long along x: translation along x is unobservable."""
    x = rng.uniform(-50, 50, n)
    side = rng.integers(0, 3, n)
    y = np.where(side == 0, -1.5, np.where(side == 1, 1.5, rng.uniform(-1.5, 1.5, n)))
    z = np.where(side == 2, -1.0, rng.uniform(-1.0, 2.0, n))
    return np.c_[x, y, z] + _noise(rng, n, sigma)


def ground_and_wall(rng, n=20000):
    """A street with one facade: translation along the wall is unobservable."""
    g = np.c_[rng.uniform(-40, 40, (n // 2, 2)), np.full(n // 2, -1.7)]
    w = np.c_[rng.uniform(-40, 40, n // 2), np.full(n // 2, 6.0), rng.uniform(-1.7, 8, n // 2)]
    return np.r_[g, w] + _noise(rng, n)


def few(rng, n=8):
    return rng.uniform(-20, 20, (n, 3))


def identical(rng, n=2000):
    return np.tile([[8.0, 3.0, 0.5]], (n, 1))


# (name, cloud maker, true motion along x of the source) ; source = target shifted
CASES = [("plane", plane, 1.0), ("grid_plane", grid_plane, 1.0), ("corridor", corridor, 2.0),
         ("corridor_smooth", lambda r: corridor(r, sigma=0.0), 2.0),
         ("ground_and_wall", ground_and_wall, 1.5), ("few_points", few, 0.5),
         ("identical_points", identical, 0.0)]


def _pair(maker, dx, seed):
    """Source and target of one static scene seen from two poses dx apart (along x)."""
    rng = np.random.default_rng(seed)
    target = maker(rng).astype(np.float32)
    resample = maker(np.random.default_rng(seed + 100)).astype(np.float32)  # new samples
    source = (resample - np.array([dx, 0, 0], np.float32)).astype(np.float32)
    T_gt = np.eye(4)
    T_gt[0, 3] = dx  # source point p lies at p + dx in the target frame
    return source, target, T_gt


def _cfg(*overrides):
    # the default matching.num_samples (5000): with 1000 the degenerate scenes stay under
    # min_inliers by count alone and the degeneracy check is not exercised
    return load_config(RegistratorConfig, overrides=["model.num_threads=1", *overrides])


@pytest.fixture(scope="module")
def registrators(tmp_path_factory):
    from integer_ros.config import ModelConfig
    from integer_ros.model.backbone import ResUNet
    from integer_ros.model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    mcfg = ModelConfig(channels=(8, 8, 16, 16), tr_channels=(8, 8, 8, 16))
    ckpt = save_checkpoint(tmp_path_factory.mktemp("w") / "random.pt", ResUNet(mcfg), mcfg)
    return {"fpfh": Registrator(_cfg("registration.method=fpfh")),
            "learned_random": Registrator(_cfg(f"model.checkpoint={ckpt}"))}


@pytest.mark.parametrize("path", ["fpfh", "learned_random"])
@pytest.mark.parametrize("name,maker,dx", CASES, ids=[c[0] for c in CASES])
def test_degenerate_scene_is_not_a_confident_wrong_pose(registrators, path, name, maker, dx):
    reg = registrators[path]
    for seed in (0, 1):
        source, target, T_gt = _pair(maker, dx, seed)
        result = reg.register(source, target)
        assert result.T_target_source.shape == (4, 4)
        assert np.isfinite(result.T_target_source).all()
        if name != "few_points":  # 8 points: no neighbourhoods, ratio 0 as well
            assert min(reg.describe(source).constraint_ratio,
                       reg.describe(target).constraint_ratio) < 0.01, name
        assert not result.constrained  # what auto's weakness reads (auto.py)
        if result.converged:
            rre, rte = transform_errors(result.T_target_source, T_gt)
            assert rte < RTE_OK_M and rre < RRE_OK_DEG, (name, path, seed, rre, rte,
                                                         result.num_inliers)


def test_a_rich_scene_is_constrained_and_still_converges():
    from integer_ros.sim import iter_scans, load_sim_config

    cfg = load_sim_config(None, ["trajectory.source=procedural", "trajectory.frames=4",
                                 "sensor.preset=hdl32", "seed=5"])
    scans = {i: (T, p[:, :3].copy()) for i, T, p in iter_scans(cfg, range(0, 4, 3))}
    (T0, p0), (T3, p3) = scans[0], scans[3]
    reg = Registrator(_cfg("registration.method=fpfh"))
    src, tgt = reg.describe(p3), reg.describe(p0)
    assert min(src.constraint_ratio, tgt.constraint_ratio) > 0.05
    result = reg.register_features(src, tgt)
    rre, rte = transform_errors(result.T_target_source, np.linalg.inv(T0) @ T3)
    assert result.converged and result.constrained and rte < 0.3 and rre < 1.0
