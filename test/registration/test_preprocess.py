"""The compiled range crop of prepare_points against numpy's masks (same points, same order)."""

import numpy as np
import pytest

from integer_ros.registration import preprocess
from integer_ros.registration.preprocess import cap_points, crop_range, prepare_points


def numpy_prepare(points, min_range, max_range, max_points, seed=0):
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    pts = pts[crop_range(pts, min_range, max_range)]
    return pts[cap_points(len(pts), max_points, seed)]


def awkward_cloud() -> np.ndarray:
    """An (N, 4) cloud viewed as (N, 3) (not contiguous, like a KITTI scan), with NaN and
    inf coordinates and points exactly on the 2 m bound."""
    rng = np.random.default_rng(0)
    x = (rng.normal(size=(20000, 4)) * 30).astype(np.float32)
    x[::97, 1] = np.nan
    x[::101, 2] = np.inf
    x[::103, 0] = -np.inf
    head = x[:500, :3]
    with np.errstate(invalid="ignore"):  # the NaN / inf rows among them stay non-finite
        x[:500, :3] = head / np.linalg.norm(head, axis=1, keepdims=True) * np.float32(2.0)
    return x[:, :3]


@pytest.mark.skipif(preprocess._crop_copy is None, reason="numba is not installed")
@pytest.mark.parametrize("bounds", [(2.0, 100.0), (0.0, np.inf), (2.0, 2.0000001), (0.1, 40.3)])
def test_compiled_crop_keeps_numpys_points(bounds):
    cloud = awkward_cloud()
    got = prepare_points(cloud, *bounds, max_points=10**9)
    want = numpy_prepare(cloud, *bounds, max_points=10**9)
    assert got.dtype == np.float32 and got.flags["C_CONTIGUOUS"]
    assert got.shape == want.shape and len(got) > 0
    np.testing.assert_array_equal(got, want)
    assert np.isfinite(got).all()


def test_cap_and_copy():
    cloud = awkward_cloud()
    got = prepare_points(cloud, 2.0, 100.0, max_points=1000, seed=3)
    np.testing.assert_array_equal(got, numpy_prepare(cloud, 2.0, 100.0, 1000, seed=3))
    assert len(got) == 1000
    contiguous = np.ascontiguousarray(cloud[np.isfinite(cloud).all(axis=1)])
    kept = prepare_points(contiguous, 0.0, np.inf, max_points=10**9)
    assert len(kept) == len(contiguous) and not np.shares_memory(kept, contiguous)


def test_real_scans_crop_alike(shared_data):
    files = sorted((shared_data / "kitti_real_11" / "velodyne").glob("*.bin"))[:3]
    if not files:
        pytest.skip("../shared/data/kitti_real_11 is absent")
    for f in files:
        scan = np.fromfile(f, np.float32).reshape(-1, 4)[:, :3]
        np.testing.assert_array_equal(prepare_points(scan, 2.0, 100.0, 400000),
                                      numpy_prepare(scan, 2.0, 100.0, 400000))
