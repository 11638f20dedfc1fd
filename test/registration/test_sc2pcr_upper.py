"""The upper-triangle compatibility pass and its power iteration against the full matrix
and :func:`leading_eigenvector`: the same entries, the same packed columns, the same
vector up to float32 summation order."""

from contextlib import contextmanager

import numpy as np
import pytest
import torch
from test_sc2pcr_bits import correspondences

from integer_ros.registration.sc2pcr import bits, upper
from integer_ros.registration.sc2pcr.compatibility import compatibility, leading_eigenvector

pytestmark = [pytest.mark.skipif(not bits.AVAILABLE, reason="numba is not installed")]


@contextmanager
def torch_threads(n: int):
    """``n`` torch (hence numba) threads meanwhile."""
    saved = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(saved)


@pytest.mark.parametrize("n", [1, 3, 63, 64, 65, 130, 1000])
@pytest.mark.parametrize("threads", [1, 2])
def test_upper_triangle_and_columns_are_the_full_pass(n, threads):
    src, tgt = correspondences(n, n)
    full_bits = np.zeros((n, bits.words(n)), np.uint64)
    full = compatibility(src, tgt, 0.6, col_bits=full_bits)  # the compiled full pass
    col_bits = np.full_like(full_bits, 12345)  # every word is written
    tri = torch.full((upper.triangle_size(n),), -7.0)
    with torch_threads(threads):
        upper.soft_upper(src, tgt, 0.6, tri, col_bits)
    mask = torch.ones(n, n, dtype=torch.bool).triu()
    assert torch.equal(tri, full[mask])  # the triangle row after row
    np.testing.assert_array_equal(col_bits, full_bits)
    with pytest.raises(ValueError, match="must hold"):
        upper.soft_upper(src, tgt, 0.6, tri[1:], col_bits)


@pytest.mark.parametrize("threads", [1, 2])
def test_power_iteration_on_the_triangle_is_leading_eigenvector(threads):
    src, tgt = correspondences(5, 3000, inlier_ratio=0.2)
    full = compatibility(src, tgt, 0.6)
    tri = torch.zeros(upper.triangle_size(len(src)))
    with torch_threads(threads):
        upper.soft_upper(src, tgt, 0.6, tri,
                         np.zeros((len(src), bits.words(len(src))), np.uint64))
        for iters, tol in ((20, 0.0), (20, 1e-4), (3, 0.0)):
            got = upper.leading_eigenvector_upper(tri, len(src), iters, tol)
            want = leading_eigenvector(full, iters, tol)
            assert got.shape == (len(src),) and got.dtype == torch.float32
            torch.testing.assert_close(got, want, atol=2e-6, rtol=1e-4)
    assert abs(float(got.norm()) - 1.0) < 1e-5
