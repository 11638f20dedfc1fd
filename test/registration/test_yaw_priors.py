"""yaw_priors.py: pose composition and the switch rule (pure; the end-to-end check with
the shipped student is in test_registrator.py)."""

import numpy as np
import pytest

from integer_ros.geometry import transform_errors, yaw_rotation
from integer_ros.registration.registrator import RegistrationResult
from integer_ros.registration.yaw_priors import search_yaw_priors


def result(inliers, T=None, overlap=float("nan")):
    r = RegistrationResult(np.eye(4) if T is None else T, inliers >= 50, inliers,
                           inliers / 1000, 1000, "learned+sc2pcr", timings_ms={"total": 10.0})
    r.overlap = overlap
    return r


def test_yaw_rotation_turns_x_onto_y():
    assert np.allclose(yaw_rotation(np.radians(90.0)) @ [1.0, 0, 0], [0, 1.0, 0])
    assert np.allclose(yaw_rotation(np.radians(30.0)) @ yaw_rotation(np.radians(-30.0)), np.eye(3))


def test_turned_pose_is_composed_back_onto_the_unturned_source():
    # truth: target = Rz(70) source + t. The attempt at prior 60 sees a residual of 10 deg.
    T_gt = np.eye(4)
    T_gt[:3, :3], T_gt[:3, 3] = yaw_rotation(np.radians(70.0)), [3.0, -1.0, 0.2]

    def attempt(yaw, T_turned):
        return result(40, T_gt @ np.linalg.inv(T_turned) if yaw == 60.0 else np.eye(4))

    def score(T):  # overlap falls with the pose error, as a real scene's does
        rre, rte = transform_errors(T, T_gt)
        return float(np.exp(-rre / 10.0 - rte))

    best = search_yaw_priors(result(30, overlap=0.1), [60, 120, 0, 420], attempt, score)
    rre, rte = transform_errors(best.T_target_source, T_gt)
    assert best.yaw_prior_deg == 60.0 and rre < 1e-6 and rte < 1e-9
    assert best.overlap == pytest.approx(1.0)
    assert best.timings_ms["total"] == pytest.approx(10.0 + best.timings_ms["yaw_priors"])


def test_a_turned_result_needs_the_margin_and_is_chosen_by_overlap_not_inliers():
    tried = []
    overlaps = {180.0: 0.34, 90.0: 0.30}

    def attempt(yaw, T_turned):
        tried.append(yaw)
        return result(500 if yaw == 90.0 else 20, T=np.diag([1.0, 1.0, 1.0, yaw]))

    def score(T):
        return overlaps[float(T[3, 3])]

    first = result(40, overlap=0.30)
    assert search_yaw_priors(first, [180, 540, 90], attempt, score, margin=0.05) is first
    assert tried == [180.0, 90.0]  # 540 = 180: tried once
    best = search_yaw_priors(result(40, overlap=0.28), [90, 180], attempt, score, margin=0.05)
    assert best.yaw_prior_deg == 180.0 and best.num_inliers == 20  # fewer inliers, more overlap


def test_a_runner_up_pose_replaces_the_result_only_with_the_margin():
    from integer_ros.registration.yaw_priors import pick_alternative

    slid, right = np.eye(4), np.eye(4)
    slid[0, 3], right[0, 3] = 6.0, 0.5
    overlaps = {6.0: 0.2, 0.5: 0.6, 9.0: 0.22}

    def score(T):
        return overlaps[float(T[0, 3])]

    far = np.eye(4)
    far[0, 3] = 9.0
    r = result(300, T=slid, overlap=0.2)
    r.alternatives = [far, right]
    assert pick_alternative(r, score, 0.05) is r
    assert r.T_target_source[0, 3] == 0.5 and r.overlap == 0.6 and r.alternative == 2
    assert r.alternatives == []
    assert r.num_inliers == 300  # the counts stay those of the SC2-PCR result

    r = result(300, T=slid, overlap=0.2)
    r.alternatives = [far]  # 0.02 more overlap: under the margin
    pick_alternative(r, score, 0.05)
    assert r.T_target_source[0, 3] == 6.0 and r.alternative == 0


def test_runner_ups_of_a_turned_attempt_are_composed_back():
    from integer_ros.registration.yaw_priors import pick_alternative

    T_turned_source = np.eye(4)
    T_turned_source[:3, :3] = yaw_rotation(np.radians(60.0))
    T_gt = np.eye(4)
    T_gt[:3, :3], T_gt[:3, 3] = yaw_rotation(np.radians(65.0)), [2.0, 0.0, 0.0]

    def score(T):
        rre, rte = transform_errors(T, T_gt)
        return float(np.exp(-rre / 10.0 - rte))

    r = result(100, T=np.eye(4), overlap=score(np.eye(4)))
    r.alternatives = [T_gt @ np.linalg.inv(T_turned_source)]  # a pose of the turned source
    pick_alternative(r, score, 0.05, T_turned_source)
    assert r.alternative == 1 and np.allclose(r.T_target_source, T_gt)
