"""Constant-velocity deskewing against a sweep simulated point by point."""

import numpy as np
import pytest

from integer_ros.geometry import invert, make_transform, rotation_about_axis, transform_points
from integer_ros.registration.deskew import deskew


def _sweep(v, w, n=2000, period=0.1, seed=0):
    """World points seen by a sensor moving with twist (v, w) from the stamp (t=0)."""
    rng = np.random.default_rng(seed)
    world = rng.uniform(-30, 30, size=(n, 3))
    t = np.linspace(-period / 2, period / 2, n)
    measured = np.empty_like(world)
    for i, ti in enumerate(t):  # the sensor pose at ti in the stamp frame
        angle = np.linalg.norm(w) * ti
        R = rotation_about_axis(w / np.linalg.norm(w), angle) if angle else np.eye(3)
        T_stamp_t = make_transform(R, np.asarray(v) * ti)
        measured[i] = transform_points(invert(T_stamp_t), world[i:i + 1])[0]
    return world, measured, t


def test_straight_drive_is_undone_exactly():
    v = np.array([10.0, 0.0, 0.0])
    world, measured, t = _sweep(v, np.zeros(3))
    assert np.abs(measured - world).max() > 0.4  # 10 m/s x 0.05 s
    out = deskew(measured, t, v, np.zeros(3))
    assert np.abs(out - world).max() < 1e-4


def test_turning_drive_comes_within_centimetres():
    v, w = np.array([8.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.6])
    world, measured, t = _sweep(v, w)
    before = np.linalg.norm(measured - world, axis=1).max()
    after = np.linalg.norm(deskew(measured, t, v, w) - world, axis=1).max()
    assert before > 0.5 and after < 0.02, (before, after)


def test_zero_twist_and_bad_input():
    pts = np.ones((5, 3), np.float32)
    assert np.array_equal(deskew(pts, np.zeros(5), np.zeros(3), np.zeros(3)), pts)
    with pytest.raises(ValueError):
        deskew(pts, np.zeros(4), np.ones(3), np.zeros(3))
    with pytest.raises(ValueError):
        deskew(pts, np.full(5, 1e9), np.ones(3), np.zeros(3))  # absolute stamps, not a sweep
