"""The compiled hypotheses pass (fit_kernel) against the torch fits it replaces: the same
transforms as weighted_kabsch to float64 rounding and the same inlier counts as
count_inliers, at one and two threads; proper rotations on sets along one line."""

import numpy as np
import pytest
import torch
from test_sc2pcr_bits import correspondences
from test_sc2pcr_upper import torch_threads

from integer_ros.registration.sc2pcr import bits, fit_kernel
from integer_ros.registration.sc2pcr.estimator import _gather
from integer_ros.registration.sc2pcr.pose_fit import count_inliers, weighted_kabsch

pytestmark = [pytest.mark.skipif(not bits.AVAILABLE, reason="numba is not installed")]


def _sets(seed: int, n: int, s: int, k: int):
    gen = torch.Generator().manual_seed(seed)
    return (torch.randint(0, n, (s, k), generator=gen),
            torch.rand(s, k, generator=gen))


@pytest.mark.parametrize(("n", "s", "k"), [(8, 1, 3), (300, 60, 20), (1500, 300, 20),
                                           (4000, 500, 40)])
@pytest.mark.parametrize("threads", [1, 2])
def test_fits_and_counts_are_the_torch_ones(n, s, k, threads):
    src, tgt = correspondences(n, n)
    members, weights = _sets(n, n, s, k)
    ref = weighted_kabsch(_gather(src, members), _gather(tgt, members), weights)
    ref_counts = count_inliers(ref, src, tgt, 0.6)
    with torch_threads(threads):
        hyps, counts = fit_kernel.hypotheses(src, tgt, members, weights, 0.6)
    assert hyps.dtype == torch.float64 and hyps.shape == (s, 4, 4)
    assert torch.allclose(hyps, ref, atol=1e-9, rtol=0)
    # float64 residuals against count_inliers' float32 expansion: a point within
    # rounding of the threshold may fall the other way
    assert (counts - ref_counts).abs().max() <= 1 and (counts != ref_counts).float().mean() < 0.01


def test_the_inlier_sets_fit_recovers_the_motion():
    src, tgt = correspondences(3, 1000, inlier_ratio=1.0)
    members = torch.arange(1000).reshape(1, -1)
    hyps, counts = fit_kernel.hypotheses(src, tgt, members, torch.ones(1, 1000), 0.1)
    yaw = 0.3
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    assert np.allclose(hyps[0, :3, :3].numpy(), R, atol=1e-3) and int(counts[0]) == 1000


def test_a_set_along_one_line_gives_a_proper_rotation_that_fits_it():
    """Many rotations fit collinear points equally well; any one must be a rotation
    (det +1, orthonormal) that maps the set onto its target."""
    t = torch.linspace(-5, 5, 10)[:, None]
    src = torch.cat([t, 0 * t, 0 * t], dim=1)
    tgt = torch.cat([0 * t, t, 0 * t], dim=1) + torch.tensor([1.0, 2.0, 3.0])
    members = torch.arange(10).reshape(1, -1)
    hyps, counts = fit_kernel.hypotheses(src, tgt, members, torch.ones(1, 10), 0.01)
    R = hyps[0, :3, :3]
    assert torch.allclose(R @ R.T, torch.eye(3, dtype=torch.float64), atol=1e-9)
    assert abs(float(torch.linalg.det(R)) - 1.0) < 1e-9 and int(counts[0]) == 10


@pytest.mark.parametrize("n", [0, 1, 2, 50, 1500, 8000])
def test_suppression_is_the_torch_one(n):
    from integer_ros.registration.sc2pcr.estimator import _beaten

    src, _ = correspondences(n, n) if n else (torch.zeros(0, 3), None)
    scores = torch.rand(n, generator=torch.Generator().manual_seed(n))
    assert torch.equal(fit_kernel.beaten(src, scores, 0.6), _beaten(src, scores, 0.6))


def test_suppression_in_a_crowd_and_among_equal_scores():
    """Every point within the radius of all others (the torch code's dense fallback):
    only the best survives; equal scores beat nobody."""
    from integer_ros.registration.sc2pcr.estimator import _beaten

    gen = torch.Generator().manual_seed(0)
    crowd = 0.05 * torch.rand(3000, 3, generator=gen)
    scores = torch.rand(3000, generator=gen)
    got = fit_kernel.beaten(crowd, scores, 0.6)
    assert torch.equal(got, _beaten(crowd, scores, 0.6))
    assert int((~got).sum()) == 1 and not got[torch.argmax(scores)]
    assert not fit_kernel.beaten(crowd[:10], torch.ones(10), 0.6).any()


def test_the_estimate_is_the_same_with_torch_fits(monkeypatch):
    """$INTEGER_ROS_SC2_FITS=torch (the bench's baseline) runs the torch seeds and fits:
    the same pose and inliers as the compiled passes on a street-sized pair."""
    from integer_ros.config import SC2PCRConfig
    from integer_ros.registration.sc2pcr.estimator import (
        SC2_FITS_ENV,
        SC2_KERNEL_ENV,
        compiled_fits,
        sc2pcr,
    )

    src, tgt = correspondences(11, 1500)
    cpu = torch.device("cpu")
    assert compiled_fits(cpu)
    fast = sc2pcr(src, tgt, SC2PCRConfig())
    monkeypatch.setenv(SC2_FITS_ENV, "torch")
    assert not compiled_fits(cpu)
    slow = sc2pcr(src, tgt, SC2PCRConfig())
    assert np.allclose(np.asarray(fast.T_target_source), np.asarray(slow.T_target_source),
                       atol=1e-6)
    assert abs(fast.num_inliers - slow.num_inliers) <= 1 and fast.num_inliers > 300
    monkeypatch.setenv(SC2_KERNEL_ENV, "float32")  # the bench's baseline: all torch
    gemm = sc2pcr(src, tgt, SC2PCRConfig())
    assert np.allclose(np.asarray(gemm.T_target_source), np.asarray(slow.T_target_source),
                       atol=1e-6) and gemm.num_inliers == slow.num_inliers
    monkeypatch.setenv(SC2_FITS_ENV, "numba")
    with pytest.raises(ValueError, match="INTEGER_ROS_SC2_FITS"):
        compiled_fits(cpu)
