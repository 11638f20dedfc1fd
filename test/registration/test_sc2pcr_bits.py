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


@pytest.mark.parametrize("n", [1, 63, 64, 65, 700, 2000])
def test_packed_product_equals_the_float32_gemm(n):
    src, tgt = correspondences(n, n)
    col_bits = np.zeros((n, bits.words(n)), np.uint64)
    soft = compatibility(src, tgt, 0.6, col_bits=col_bits)
    seeds = torch.from_numpy(np.random.default_rng(0).choice(n, min(n, 97), replace=False))
    got = bits.second_order(soft.index_select(0, seeds), col_bits)
    want = second_order_compatibility(hard_compatibility_(soft.clone()), seeds)
    assert got.dtype == want.dtype == torch.float32
    assert torch.equal(got, want)
    # the packed columns are the hard matrix's columns
    unpacked = np.unpackbits(col_bits.view(np.uint8), axis=1, bitorder="little")[:, :n]
    np.testing.assert_array_equal(unpacked.T, (soft > 0).numpy())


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
