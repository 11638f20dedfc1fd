"""The node's policies as pure classes: queue, pairing, keyframes, odometry, covariance."""

import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from integer_ros.geometry import invert, make_transform, yaw_rotation
from integer_ros.registration.odometry import (
    HUGE_VARIANCE,
    KeyframePolicy,
    OdometryTracker,
    covariance_from_inliers,
    inliers_from_covariance,
    rotation_vector,
    twist_from_motion,
)
from integer_ros.ros.pairing import DropOldestQueue, StampPairer
from integer_ros.ros.stats import RollingStats

ROOT = Path(__file__).resolve().parents[2]
MS = 1_000_000


# --------------------------------------------------------------------------- queue

def test_queue_drops_the_oldest_and_counts_it():
    q = DropOldestQueue(2)
    assert q.put("a") is None and q.put("b") is None
    assert q.put("c") == "a"
    assert q.put("d") == "b"
    assert q.dropped == 2 and len(q) == 2
    assert [q.get(0), q.get(0), q.get(0)] == ["c", "d", None]


def test_queue_get_wakes_on_put_and_on_close():
    q = DropOldestQueue(1)
    got = []
    t = threading.Thread(target=lambda: got.append(q.get(timeout=5.0)))
    t.start()
    q.put(7)
    t.join(2.0)
    assert got == [7]
    t = threading.Thread(target=lambda: got.append(q.get(timeout=5.0)))
    t.start()
    q.close()
    t.join(2.0)
    assert not t.is_alive() and got == [7, None]
    with pytest.raises(ValueError, match="maxsize"):
        DropOldestQueue(0)


# --------------------------------------------------------------------------- pairing

def test_pairer_matches_within_slop_and_returns_source_first():
    p = StampPairer(slop_ns=50 * MS)
    assert p.add("source", 1000 * MS, "s1") is None
    assert p.add("target", 1030 * MS, "t1") == ("s1", "t1")
    assert p.add("target", 2000 * MS, "t2") is None
    assert p.add("source", 2049 * MS, "s2") == ("s2", "t2")
    assert p.pending() == 0 and p.unpaired == 0


def test_pairer_discards_what_can_no_longer_pair():
    p = StampPairer(slop_ns=50 * MS)
    p.add("source", 1000 * MS, "s1")  # its target never comes
    p.add("target", 1100 * MS, "t_far")  # 100 ms away: no pair; s1 is now hopeless
    assert p.unpaired == 1
    assert p.add("source", 1120 * MS, "s2") == ("s2", "t_far")
    assert p.pending() == 0


def test_pairer_jittered_streams_pair_every_message():
    rng = np.random.default_rng(0)
    p = StampPairer(slop_ns=30 * MS)
    pairs = []
    for k in range(50):
        base = k * 100 * MS
        s, t = base + int(rng.uniform(-10, 10) * MS), base + int(rng.uniform(-10, 10) * MS)
        order = [("source", s, f"s{k}"), ("target", t, f"t{k}")]
        if rng.uniform() < 0.5:
            order.reverse()
        for side, stamp, item in order:
            r = p.add(side, stamp, item)
            if r:
                pairs.append(r)
    assert pairs == [(f"s{k}", f"t{k}") for k in range(50)]
    assert p.unpaired == 0


def test_pairer_bounds_a_silent_partner():
    p = StampPairer(slop_ns=1, max_pending=3)
    for k in range(10):
        p.add("source", k, k)  # stamps 1 ns apart but the target topic is silent
    assert p.pending() <= 3 and p.unpaired >= 7
    with pytest.raises(ValueError, match="side"):
        p.add("left", 0, None)


# --------------------------------------------------------------------------- odometry

def _motion(step_m=1.0, yaw_deg=2.0):
    return make_transform(yaw_rotation(np.radians(yaw_deg)), [step_m, 0.1, 0.0])


def test_tracker_chains_relative_poses_into_odometry():
    tr = OdometryTracker(KeyframePolicy())
    step = tr.start("f0", 0)
    assert np.allclose(step.T_odom_sensor, np.eye(4)) and step.new_keyframe
    M = _motion()
    cov = covariance_from_inliers(200, True, 0.6)
    expected = np.eye(4)
    for k in range(1, 6):
        step = tr.update(f"f{k}", k * 100 * MS, M, True, cov)
        expected = expected @ M
        assert np.allclose(step.T_odom_sensor, expected)
        assert step.new_keyframe and tr.keyframe.features == f"f{k}"
    assert np.allclose(step.cov, 5 * cov)
    assert step.dt_s == pytest.approx(0.1)
    # 1 m (plus 0.1 m sideways) per 0.1 s, expressed in the current sensor frame
    assert np.linalg.norm(step.linear) == pytest.approx(np.hypot(1.0, 0.1) / 0.1)
    assert step.angular[2] == pytest.approx(np.radians(2.0) / 0.1)


def test_tracker_holds_the_pose_and_reanchors_on_a_failed_pair():
    tr = OdometryTracker(KeyframePolicy())
    tr.start("f0", 0)
    M, cov = _motion(), covariance_from_inliers(100, True, 0.6)
    good = tr.update("f1", 100 * MS, M, True, cov).T_odom_sensor
    step = tr.update("f2", 200 * MS, np.eye(4) * 7, False, covariance_from_inliers(5, False, 0.6))
    assert step.T_odom_sensor is None and tr.breaks == 1
    assert tr.keyframe.features == "f2" and np.allclose(tr.keyframe.T_odom_sensor, good)
    step = tr.update("f3", 300 * MS, M, True, cov)  # chained from the held pose
    assert np.allclose(step.T_odom_sensor, good @ M)
    assert np.allclose(step.linear, 0) and step.dt_s == 0.0  # the twist over a break is unknown


def test_keyframe_policy_distance_and_time():
    tr = OdometryTracker(KeyframePolicy(distance=2.5, time=0.0))
    tr.start("kf", 0)
    M = make_transform(np.eye(3), [1.0, 0, 0])
    cov = covariance_from_inliers(100, True, 0.6)
    # each scan is registered to the keyframe: relative poses grow 1, 2, 3 m
    s1 = tr.update("a", 1, M, True, cov)
    s2 = tr.update("b", 2, M @ M, True, cov)
    assert not s1.new_keyframe and not s2.new_keyframe and tr.keyframe.features == "kf"
    s3 = tr.update("c", 3, M @ M @ M, True, cov)
    assert s3.new_keyframe and tr.keyframe.features == "c"
    assert np.allclose(s3.T_odom_sensor[:3, 3], [3, 0, 0])
    assert KeyframePolicy(time=0.5).is_new_keyframe(np.eye(4), 0.6)
    assert not KeyframePolicy(time=0.5).is_new_keyframe(np.eye(4), 0.4)
    assert KeyframePolicy().is_new_keyframe(np.eye(4), 0.0)


def test_tracker_reset_and_misuse():
    tr = OdometryTracker(KeyframePolicy())
    with pytest.raises(RuntimeError, match="before start"):
        tr.update("x", 0, np.eye(4), True, np.eye(6))
    tr.start("a", 0)
    tr.update("b", 1, _motion(), True, np.eye(6))
    tr.reset()
    assert not tr.started and np.allclose(tr.T_odom_sensor, np.eye(4))


def test_covariance_round_trips_the_inlier_count():
    cov = covariance_from_inliers(250, True, 0.6)
    assert cov.shape == (6, 6) and np.allclose(cov, np.diag(np.diag(cov)))
    assert cov[0, 0] > cov[3, 3] > 0
    assert covariance_from_inliers(500, True, 0.6)[0, 0] < cov[0, 0]  # more inliers, surer
    assert inliers_from_covariance(cov, 0.6) == (True, 250)
    bad = covariance_from_inliers(250, False, 0.6)
    assert np.all(np.diag(bad) == HUGE_VARIANCE)
    assert inliers_from_covariance(bad, 0.6) == (False, 0)


def test_rotation_vector_and_twist():
    for angle in (0.0, 1e-6, 0.3, 3.0, np.pi - 1e-8):
        axis = np.array([0.2, -0.5, 0.8]) / np.linalg.norm([0.2, -0.5, 0.8])
        from integer_ros.geometry import rotation_about_axis
        w = rotation_vector(rotation_about_axis(axis, angle))
        assert np.linalg.norm(w) == pytest.approx(angle, abs=1e-6)
        if 1e-3 < angle < 3.1:
            assert np.allclose(w / angle, axis, atol=1e-6)
    lin, ang = twist_from_motion(_motion(), 0.0)
    assert not lin.any() and not ang.any()
    T = _motion()
    lin, _ = twist_from_motion(T, 0.5)
    assert np.allclose(lin, T[:3, :3].T @ T[:3, 3] / 0.5)
    assert np.allclose(invert(T) @ T, np.eye(4))


# --------------------------------------------------------------------------- stats

def test_rolling_stats_window():
    s = RollingStats(window=10)
    assert s.summary("x")["count"] == 0
    for v in range(100):
        s.add("x", v)
    out = s.summary("x")
    assert out["count"] == 10 and out["last"] == 99 and out["median"] == pytest.approx(94.5)
    s.add_all({"a": 1.0}, prefix="stage_")
    assert "stage_a" in s.names()


# --------------------------------------------------------------------------- boundary

PURE_IMPORT_CHECK = r"""
import sys

class Block:
    def find_spec(self, name, path=None, target=None):
        top = name.split('.')[0]
        if top in ('rclpy', 'sensor_msgs', 'geometry_msgs', 'nav_msgs', 'std_srvs', 'std_msgs',
                   'diagnostic_msgs', 'rosgraph_msgs', 'builtin_interfaces', 'rcl_interfaces'):
            raise ImportError('blocked for the test: ' + name)
        return None

sys.meta_path.insert(0, Block())
import integer_ros.ros, integer_ros.ros.pairing, integer_ros.ros.stats, integer_ros.registration.odometry
import integer_ros.cli.ros
from integer_ros.cli.main import build_parser
build_parser().parse_args(['register', '--ros-args', '-p', 'a:=1'])
print('ok')
"""


def test_pure_modules_and_the_ros_verbs_import_without_rclpy():
    proc = subprocess.run([sys.executable, "-c", PURE_IMPORT_CHECK], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "ok"


def test_silence_watch_fires_once_per_silent_stretch():
    pytest.importorskip("rclpy")
    from integer_ros.ros.input_qos import SilenceWatch

    w = SilenceWatch(10.0)
    assert not w.update(0.0, 0, 0) and not w.update(50.0, 0, 0)  # no best-effort publisher
    assert not w.update(51.0, 1, 0)  # matched now: the stretch starts here
    assert not w.update(60.0, 1, 0)
    assert w.update(61.0, 1, 0) and w.silent  # 10 s of nothing
    assert not w.update(70.0, 1, 0) and w.silent  # said once
    assert not w.update(71.0, 1, 1) and not w.silent  # a cloud ends the stretch
    assert not w.update(80.0, 1, 1)
    assert w.update(81.5, 1, 1)  # silent again for 10 s
    assert not w.update(82.0, 0, 1) and not w.silent  # the publisher left
