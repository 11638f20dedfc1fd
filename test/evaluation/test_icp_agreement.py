"""Scoring without ground truth: the chained ICP reference and the agreement measure."""

import numpy as np
from synthetic_street import street_scene as _scene
from synthetic_street import true_poses

from integer_ros.evaluation.icp_agreement import agreement, format_agreement, icp_chain
from integer_ros.geometry import invert, transform_errors, transform_points


def _scans(n: int):
    rng = np.random.default_rng(3)
    world, T = _scene(rng), true_poses(n)
    scans = []
    for Tw in T:
        local = transform_points(invert(Tw), world)
        keep = (np.linalg.norm(local, axis=1) < 35.0) & (rng.uniform(size=len(local)) < 0.7)
        scans.append(local[keep].astype(np.float32))
    return scans, T


def test_chained_icp_recovers_the_true_relative_poses():
    scans, T = _scans(5)
    ref = icp_chain(scans, max_gap=3)
    assert ref.pairs == [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (1, 4), (2, 3), (2, 4), (3, 4)]
    for (i, j), T_est in ref.T.items():
        rre, rte = transform_errors(T_est, invert(T[i]) @ T[j])
        assert rre < 0.5 and rte < 0.1, (i, j, rre, rte)


def test_agreement_scores_a_real_registrator_against_the_reference():
    from integer_ros.config import RegistratorConfig, load_config
    from integer_ros.registration.registrator import Registrator

    scans, _ = _scans(4)
    ref = icp_chain(scans, max_gap=2)
    reg = Registrator(load_config(RegistratorConfig, None, [
        "registration.method=fpfh", "matching.num_samples=1500", "model.num_threads=1"]))
    a = agreement(reg, scans, ref)
    assert a["pairs"] == len(ref.pairs) == 5
    assert a["agree_pct"] >= 80.0 and a["median_rte_m"] < 0.3  # 1-2 m apart: easy pairs
    # a reference moved by 1 m: nothing agrees any more
    shifted = type(ref)(ref.pairs, {k: v @ np.array([[1, 0, 0, 1.0], [0, 1, 0, 0], [0, 0, 1, 0],
                                                     [0, 0, 0, 1]]) for k, v in ref.T.items()})
    assert agreement(reg, scans, shifted)["agree_pct"] == 0.0
    assert "agree %" in format_agreement([("fpfh", a)])
