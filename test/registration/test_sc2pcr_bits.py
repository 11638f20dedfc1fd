"""The compiled compatibility pass and the packed-bit SC2 product against the torch code
they replace: the same matrix up to the torch pass's rounding, the same counts, the same
estimate."""

import numpy as np
import pytest
import torch

from integer_ros.config import SC2PCRConfig
from integer_ros.registration.sc2pcr import bits
from integer_ros.registration.sc2pcr.compatibility import (
    compatibility,
    hard_compatibility_,
    second_order_compatibility,
)
from integer_ros.registration.sc2pcr.estimator import SC2_KERNEL_ENV, sc2_kernel, sc2pcr

pytestmark = [pytest.mark.usefixtures("one_torch_thread"),
              pytest.mark.skipif(not bits.AVAILABLE, reason="numba is not installed")]


def correspondences(seed: int, n: int, inlier_ratio: float = 0.3):
    """``(src, tgt)`` float32, centred: a rigid motion of a street-sized scene plus outliers."""
    rng = np.random.default_rng(seed)
    src = rng.uniform([-40, -40, -2], [40, 40, 4], (n, 3))
    yaw = 0.3
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    tgt = src @ R.T + [2.0, -1.0, 0.1] + rng.normal(0, 0.02, (n, 3))
    out = rng.permutation(n)[int(n * inlier_ratio):]
    tgt[out] = rng.uniform([-40, -40, -2], [40, 40, 4], (len(out), 3))
    return (torch.from_numpy(src - src.mean(0)).float(),
            torch.from_numpy(tgt - tgt.mean(0)).float())


@pytest.mark.parametrize(("n", "k"), [(1, 1), (63, 30), (64, 30), (65, 64), (700, 30),
                                      (2000, 30), (2000, 2000)])
def test_packed_top_entries_are_the_top_of_the_float32_gemm(n, k):
    """The kernel keeps the k largest SC2 entries of each seed's row as it counts: the
    counts and columns of a stable descending sort of the float32 GEMM's rows (equal
    counts: lowest column first; rows with fewer than k compatible columns end in the
    first incompatible ones, count 0)."""
    src, tgt = correspondences(n, n)
    col_bits = np.zeros((n, bits.words(n)), np.uint64)
    soft = compatibility(src, tgt, 0.6, col_bits=col_bits)
    seeds = torch.from_numpy(np.random.default_rng(0).choice(n, min(n, 97), replace=False))
    vals, idx = bits.second_order_top(soft.index_select(0, seeds), col_bits, k)
    want = second_order_compatibility(hard_compatibility_(soft.clone()), seeds)  # (S, N)
    order = torch.sort(want, dim=1, descending=True, stable=True)
    assert vals.dtype == torch.float32 and idx.dtype == torch.int64
    assert torch.equal(vals, order.values[:, :k])
    assert torch.equal(idx, order.indices[:, :k])
    assert bool((vals[:, 0] > 0).all())  # a seed is compatible with itself
    if 1 < k and n // 2 <= k:  # rows with fewer compatible columns than k: zero-filled
        assert bool((vals == 0).any())
    # the packed columns are the hard matrix's columns
    unpacked = np.unpackbits(col_bits.view(np.uint8), axis=1, bitorder="little")[:, :n]
    np.testing.assert_array_equal(unpacked.T, (soft > 0).numpy())
    with pytest.raises(ValueError, match="k must be"):
        bits.second_order_top(soft.index_select(0, seeds), col_bits, n + 1)


@pytest.mark.parametrize("n", [1, 65, 2000])
def test_compiled_compatibility_is_the_torch_matrix(n):
    """The one-pass numba matrix (direct differences) is the blocked torch pass's (a
    matmul expansion, ~1e-3 off for points 40 m out) within its rounding, exactly
    symmetric, and its bits are its own ``> 0``; a wrong sign or threshold fails."""
    src, tgt = correspondences(n + 1, n)
    col_bits = np.zeros((n, bits.words(n)), np.uint64)
    got = compatibility(src, tgt, 0.6, col_bits=col_bits)  # numba on the CPU
    want = compatibility(src, tgt, 0.6)  # torch blocks
    d = (torch.cdist(src.double(), src.double()) - torch.cdist(tgt.double(), tgt.double()))
    exact = (1.0 - d * d / 0.36).clamp(min=0.0)  # float64 reference
    assert float((got.double() - exact).abs().max()) < 1e-4  # float32 at 50 m: ~3e-5
    assert float((want.double() - exact).abs().max()) < 3e-3
    assert torch.equal(got, got.T)
    unpacked = np.unpackbits(col_bits.view(np.uint8), axis=1, bitorder="little")[:, :n]
    np.testing.assert_array_equal(unpacked, (got > 0).numpy())
    assert int(((got > 0) != (want > 0)).sum()) <= max(2, n * n // 100000)


@pytest.mark.parametrize("threads", [1, 2])
def test_bits_kernel_gives_the_float32_estimate(monkeypatch, threads):
    src, tgt = correspondences(3, 3000)
    saved = torch.get_num_threads()
    torch.set_num_threads(threads)
    results = {}
    try:
        for kernel in ("float32", "bits"):
            monkeypatch.setenv(SC2_KERNEL_ENV, kernel)
            assert sc2_kernel(torch.device("cpu")) == kernel
            results[kernel] = sc2pcr(src, tgt, SC2PCRConfig())
    finally:
        torch.set_num_threads(saved)
    a, b = results["float32"], results["bits"]
    # the bits kernel's matrix comes from the compiled pass, exact where the torch one
    # rounds: the same pose to float32 rounding, the same inliers
    np.testing.assert_allclose(a.T_target_source, b.T_target_source, atol=1e-4)
    np.testing.assert_array_equal(a.inlier_mask, b.inlier_mask)
    assert a.num_seeds == b.num_seeds and a.num_inliers > 800


def test_kernel_choice(monkeypatch):
    monkeypatch.setenv(SC2_KERNEL_ENV, "fast")
    with pytest.raises(ValueError, match="INTEGER_ROS_SC2_KERNEL"):
        sc2_kernel(torch.device("cpu"))
    monkeypatch.delenv(SC2_KERNEL_ENV)
    assert sc2_kernel(torch.device("cpu")) in ("bits", "int8")
    assert sc2_kernel(torch.device("meta")) == "float32"


def _stage_one(src, tgt, n, k1, num_seeds):
    col_bits = np.zeros((n, bits.words(n)), np.uint64)
    soft = compatibility(src, tgt, 0.6, col_bits=col_bits)
    seeds = torch.from_numpy(np.random.default_rng(1).choice(n, num_seeds, replace=False))
    _, first = bits.second_order_top(soft.index_select(0, seeds), col_bits, k1)
    return seeds, first


@pytest.mark.parametrize(("n", "k1", "k2"), [(40, 30, 20), (3000, 30, 20), (3000, 12, 12)])
def test_compiled_consensus_is_the_torch_consensus(n, k1, k2):
    """Stage 2 and the set weights per seed in one compiled loop: the members of a stable
    top-k2 of the torch shared-neighbour counts, and the torch power-iteration weights
    (exact arithmetic at a fixed iteration count, within the tolerance when it stops
    early).  Distances on the threshold may round the other way in torch's cdist."""
    from integer_ros.registration.sc2pcr import consensus_kernel
    from integer_ros.registration.sc2pcr.compatibility import _gather, consensus_weights

    src, tgt = correspondences(n + 7, n)
    seeds, first = _stage_one(src, tgt, n, k1, min(n, 200))
    members, weights = consensus_kernel.consensus(src, tgt, seeds, first, k2, 0.6, 20, 0.0)
    # the torch stage 2 with a stable top-k (torch.topk leaves equal counts' order open)
    ps, pt = _gather(src.double(), first), _gather(tgt.double(), first)
    local = (torch.cdist(ps, ps) - torch.cdist(pt, pt)).abs() < 0.6
    ss, st = src.double()[seeds], tgt.double()[seeds]
    to_seed = (((ps - ss[:, None]).norm(dim=-1) - (pt - st[:, None]).norm(dim=-1)).abs()
               < 0.6).double()
    shared = (to_seed[:, None, :] @ local.double())[:, 0] * to_seed
    order = torch.sort(shared, dim=1, descending=True, stable=True).indices[:, :k2]
    want = first.gather(1, order)
    agree = (members == want).all(dim=1)
    assert float(agree.float().mean()) >= 0.98, int((~agree).sum())  # float64 vs float32
    assert members.shape == (len(seeds), k2) and weights.shape == (len(seeds), k2)
    # weights: the torch power iteration on the same sets
    ref = consensus_weights(_gather(src, members), _gather(tgt, members), 0.6, 20, 0.0)
    torch.testing.assert_close(weights, ref, atol=2e-5, rtol=1e-4)
    torch.testing.assert_close(weights.sum(dim=1), torch.ones(len(seeds)), atol=1e-5,
                               rtol=0)
    _, w_early = consensus_kernel.consensus(src, tgt, seeds, first, k2, 0.6, 20, 1e-4)
    assert float((w_early - weights).abs().max()) < 1e-3


def test_compiled_consensus_keeps_a_lone_seed_uniform():
    """A set with no compatible pair at all gets uniform weights, as in torch."""
    from integer_ros.registration.sc2pcr import consensus_kernel

    src = torch.tensor([[0.0, 0, 0], [10, 0, 0], [0, 20, 0], [30, 30, 0]])
    tgt = torch.tensor([[0.0, 0, 0], [0, 0, 50], [70, 0, 0], [0, -90, 0]])
    first = torch.tensor([[0, 1, 2, 3]])
    members, weights = consensus_kernel.consensus(src, tgt, torch.tensor([0]), first, 3, 0.6,
                                                  20, 1e-4)
    assert members[0, 0] == 0  # the seed shares itself
    torch.testing.assert_close(weights, torch.full((1, 3), 1 / 3))
