"""Synthetic teacher initialisation: claimed overlap, exact transform, periodic sampling."""

import numpy as np
import pytest

from integer_ros.geometry import invert, transform_points
from integer_ros.train.config import STIConfig
from integer_ros.train.sti import make_fragment_pair, overlapping_crops, periodic_mask


def _scan(n: int = 20_000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r, a = rng.uniform(3, 60, n), rng.uniform(-np.pi, np.pi, n)
    return np.c_[r * np.cos(a), r * np.sin(a), rng.uniform(-1.7, 3, n)].astype(np.float32)


@pytest.mark.parametrize("overlap", [0.3, 0.6, 0.9, 1.0])
def test_crops_share_the_claimed_fraction(overlap):
    pts = _scan()
    a, b = overlapping_crops(pts, overlap, np.random.default_rng(1))
    shared = len(np.intersect1d(a, b))
    assert len(a) == len(b)
    assert shared / len(a) == pytest.approx(overlap, abs=2e-4)
    assert len(np.union1d(a, b)) == len(pts)  # together the crops cover the scan


def test_fragments_have_the_exact_known_transform_and_the_overlap():
    pts = _scan()
    cfg = STIConfig(jitter=0.0)
    pair = make_fragment_pair(pts, cfg, np.random.default_rng(2))
    # without jitter the target is exactly the moved scan rows
    assert np.allclose(pair.target, transform_points(pair.T_target_source,
                                                     pts[pair.target_index]), atol=1e-4)
    assert np.allclose(pair.source, pts[pair.source_index])
    back = transform_points(invert(pair.T_target_source), pair.target)
    assert np.allclose(back, pts[pair.target_index], atol=1e-4)
    assert cfg.overlap_min <= pair.overlap <= cfg.overlap_max
    R = pair.T_target_source[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1)
    # thinning keeps part of each crop, and the two fragments share surface points
    assert 0.2 * len(pts) < len(pair.source) < len(pts)
    assert len(np.intersect1d(pair.source_index, pair.target_index)) > 0


def test_fragments_are_noisy_and_seeded():
    pts = _scan()
    cfg = STIConfig()
    a = make_fragment_pair(pts, cfg, np.random.default_rng(3))
    b = make_fragment_pair(pts, cfg, np.random.default_rng(3))
    assert np.array_equal(a.source, b.source) and np.array_equal(a.T_target_source,
                                                                 b.T_target_source)
    err = np.linalg.norm(a.source - pts[a.source_index], axis=1)
    assert 0 < np.median(err) < 5 * cfg.jitter


@pytest.mark.parametrize("prop", [0.25, 0.5, 0.8])
def test_periodic_sampling_keeps_prop_of_each_period(prop):
    d = np.linspace(0, 100, 100_001, dtype=np.float64)
    pts = np.c_[d, np.zeros_like(d), np.zeros_like(d)]
    keep = periodic_mask(pts, np.zeros(3), period=4.0, prop=prop)
    assert keep.mean() == pytest.approx(prop, abs=0.01)
    assert keep[0] and not keep[np.searchsorted(d, 2.0)]  # band centred on d = 0 mod period
