"""Frames of the register node: base extrinsic, TF content, the publish_tf switch."""

from __future__ import annotations

import numpy as np
import pytest

from integer_ros.geometry import invert, make_transform, rotation_about_axis
from integer_ros.registration.odometry import twist_from_motion
from integer_ros.ros.frames import BaseFrame, transform_from_xyz_rpy


def test_xyz_rpy_follows_ros_fixed_axes():
    T = transform_from_xyz_rpy([1, 2, 3, 0, 0, np.pi / 2])
    assert np.allclose(T[:3, 3], [1, 2, 3])
    assert np.allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0])  # yaw 90 deg: x -> y
    T = transform_from_xyz_rpy([0, 0, 0, 0.1, 0.2, 0.3])
    R = (rotation_about_axis([0, 0, 1], 0.3) @ rotation_about_axis([0, 1, 0], 0.2)
         @ rotation_about_axis([1, 0, 0], 0.1))
    assert np.allclose(T[:3, :3], R)


def test_base_odometry_and_twist_match_the_base_motion():
    """A sensor 1.5 m ahead of and 1.8 m above the base, yawed: the base's own motion."""
    B = transform_from_xyz_rpy([1.5, 0.0, 1.8, 0.0, 0.05, 0.3])
    frames = BaseFrame(B)
    # the vehicle (base) drives 1 m forward while turning 0.1 rad in 0.1 s
    M_base = make_transform(rotation_about_axis([0, 0, 1], 0.1), [1.0, 0.05, 0.0])
    M_sensor = invert(B) @ M_base @ B
    assert np.allclose(frames.pose(M_sensor), M_base)
    v_s, w_s = twist_from_motion(M_sensor, 0.1)
    v_b, w_b = frames.twist(v_s, w_s, 0.1)
    v_ref, w_ref = twist_from_motion(M_base, 0.1)
    assert np.allclose(w_b, w_ref)
    assert np.allclose(v_b, v_ref)
    v0, w0 = frames.twist(v_s, w_s, 0.0)  # instantaneous: first order in the turn
    assert np.allclose(w0, w_ref) and np.allclose(v0, v_ref, atol=0.1)
    assert frames.covariance(np.eye(6)).shape == (6, 6)
    assert BaseFrame(np.eye(4)).identity and not frames.identity
