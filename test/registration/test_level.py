"""A scan's up direction and the rotation that levels it (registration/level.py), and
the registrator describing levelled scans (``data.level``)."""

import math

import numpy as np
import pytest
from synthetic_street import street_scene

from integer_ros.geometry import make_transform, rotation_about_axis
from integer_ros.registration.level import level_rotation, levelled, up_direction
from integer_ros.registration.preprocess import voxelize

VOXEL = 0.5


def _tilt(deg: float, axis_deg: float) -> np.ndarray:
    """Rotation by ``deg`` about the horizontal axis at azimuth ``axis_deg``."""
    a = math.radians(axis_deg)
    return rotation_about_axis([math.cos(a), math.sin(a), 0.0], math.radians(deg))


def _street(seed: int = 0) -> np.ndarray:
    """The street seen from inside it (x = 20), z up, centred on the sensor."""
    return (street_scene(np.random.default_rng(seed)) - [20.0, 0.0, 0.0]).astype(np.float32)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, float(a @ b) / np.linalg.norm(a) / np.linalg.norm(b))))


@pytest.mark.parametrize("tilt_deg,axis_deg", [(0.0, 0.0), (12.0, 30.0), (20.0, 200.0),
                                               (30.0, 95.0)])
def test_up_direction_finds_the_tilted_ground(tilt_deg, axis_deg):
    R = _tilt(tilt_deg, axis_deg)
    pts = _street() @ R.T.astype(np.float32)
    up = up_direction(pts[voxelize(pts, VOXEL)[1]], 3 * VOXEL)
    assert up is not None
    assert _angle_deg(up, R @ [0.0, 0.0, 1.0]) < 1.0


def test_up_direction_is_none_without_horizontal_surfaces():
    rng = np.random.default_rng(1)
    wall = np.c_[rng.uniform(-5, 5, 4000), np.full(4000, 3.0), rng.uniform(0, 4, 4000)]
    assert up_direction(wall, 1.5) is None
    assert up_direction(wall[:10], 1.5) is None


@pytest.mark.parametrize("up", [[0.0, 0.0, 1.0], [0.3, -0.2, 0.93], [0.0, 0.0, -1.0],
                                [1.0, 0.0, 0.0]])
def test_level_rotation_turns_up_onto_z(up):
    up = np.asarray(up) / np.linalg.norm(up)
    R = level_rotation(up)
    np.testing.assert_allclose(R @ up, [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_levelled_tilted_scan_keeps_its_yaw():
    """Levelled, a scan tilted by 15 deg is the upright scan turned about z only: the
    yaw is the network's to handle, the level is the scene's. No points: no rotation."""
    pts = _street()
    R = _tilt(15.0, 60.0)
    tilted = pts @ R.T.astype(np.float32)
    out, L = levelled(tilted, VOXEL)
    np.testing.assert_array_equal(out, tilted @ L.T.astype(np.float32))
    back = L @ R  # the upright scan's frame to the levelled one
    assert _angle_deg(back @ [0.0, 0.0, 1.0], np.array([0.0, 0.0, 1.0])) < 1.0
    assert abs(math.degrees(math.atan2(back[1, 0], back[0, 0]))) < 5.0  # smallest rotation
    empty = np.zeros((0, 3), np.float32)
    assert levelled(empty, VOXEL)[1] is None and len(levelled(empty, VOXEL)[0]) == 0


def test_registrator_describes_a_levelled_scan_in_its_own_frame():
    """With data.level the keypoints are points of the scan as given (turned back), and a
    tilted copy registers onto the upright scan; without it no level is timed."""
    from integer_ros.config import RegistratorConfig, from_dict
    from integer_ros.registration.registrator import Registrator

    def registrator(level):
        return Registrator(from_dict(RegistratorConfig, {
            "data": {"voxel_size": 0.5, "max_range": 60.0, "level": level},
            "model": {"checkpoint": "coarse50", "num_threads": 1},
            "matching": {"num_samples": 1500}, "registration": {"method": "learned"}}))

    reg = registrator(True)
    pts = _street()
    T = make_transform(_tilt(10.0, 120.0), [1.0, 0.5, 0.0])
    tilted = (pts @ T[:3, :3].T + T[:3, 3]).astype(np.float32)  # the source, tilted
    described = reg.describe(tilted)
    assert described.timings_ms["level"] >= 0.0
    some = described.keypoints[:200]
    assert float(np.min(np.linalg.norm(some[:, None] - tilted[None], axis=2), axis=1).max()) < 1e-3
    result = reg.register_features(described, reg.describe(pts))
    assert result.converged
    err = result.T_target_source @ T  # T_target_source is T^-1
    assert np.linalg.norm(err[:3, 3]) < 0.3
    assert math.degrees(math.acos(min(1.0, (np.trace(err[:3, :3]) - 1) / 2))) < 2.0
    assert "level" not in registrator(False).describe(pts).timings_ms
