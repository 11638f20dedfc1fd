"""Clouds of real size from a driver on Fast DDS defaults reach the node as documented.

The node runs as the README says (the shipped Fast DDS profile exported, parameters from
a params file); the driver is a plain rclpy process WITHOUT the profile.  A best-effort
reader of ~2 MB clouds loses the whole cloud with any of its ~32 fragments, so the node's
default input QoS (``node.qos: auto``) turns reliable once the driver is, and stays best
effort for a best-effort driver.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from ros_helpers import merge, wait_for, wait_ready

from integer_ros.ros.tools.harness import Recorder

pytestmark = pytest.mark.ros
DRIVER = Path(__file__).with_name("plain_driver.py")
# registration is not the point here: a coarse grid keeps the CPU free for DDS
CHEAP = {"model": {"checkpoint": "none"}, "data": {"voxel_size": 3.0},
         "fpfh": {"voxel_size": 3.0, "normal_radius": 6.0, "feature_radius": 9.0},
         "matching": {"num_samples": 300}, "node": {"queue_size": 20}}


def _driver(env, reliability: str, count: int, points: int) -> subprocess.Popen:
    env = {k: v for k, v in env.items() if k != "FASTRTPS_DEFAULT_PROFILES_FILE"}
    return subprocess.Popen([sys.executable, str(DRIVER), "/points", reliability, str(count),
                             str(points), "1.0"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _received(rec: Recorder) -> int:
    return int(rec.run.diagnostics.get("scans_received", 0))


@pytest.mark.parametrize("reliability,count,points,expect_qos", [
    ("reliable", 10, 125_000, "reliable"),  # 2.0 MB, an HDL-64E scan
    ("best_effort", 5, 2_000, "sensor_data"),
])
def test_a_driver_without_the_profile_reaches_the_node(start_node, graph, ros_env,
                                                       reliability, count, points, expect_qos):
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" in ros_env  # the node runs as documented
    node = start_node(merge(CHEAP, {}))
    rec = Recorder(graph.node, lockstep=False, probe=False)
    wait_ready(node, rec)
    driver = _driver(ros_env, reliability, count, points)
    try:
        wait_for(lambda: _received(rec) >= count, 60 + 3 * count,
                 f"{count} clouds (diagnostics: {rec.run.diagnostics})", node)
    finally:
        out, _ = driver.communicate(timeout=120)
    assert driver.returncode == 0, out
    assert f"published {count} clouds of {16 * points} bytes" in out
    wait_for(lambda: rec.run.diagnostics.get("input_qos", "").endswith(expect_qos), 10,
             "the input QoS in diagnostics", node)
    assert _received(rec) == count
    assert node.stop() == 0


@pytest.mark.slow  # 14 s of 2 MB clouds, longer than the node's silence window
def test_big_best_effort_clouds_from_a_default_driver_arrive_or_the_node_says_why(
        start_node, graph, ros_env):
    """2 MB best-effort clouds from a driver on Fast DDS defaults: its 512 KiB segment
    loses them whatever the reader does (0 of 5 measured at idle, docs/ROS_INTERFACE.md
    "QoS"); the node must not stay silent: a WARN line and ``input_hint`` name the fix."""
    count = 14  # 4 s settle + 14 s of clouds: longer than the node's 10 s silence window
    node = start_node(merge(CHEAP, {}))
    rec = Recorder(graph.node, lockstep=False, probe=False)
    wait_ready(node, rec)
    driver = _driver(ros_env, "best_effort", count, 125_000)
    hinted = []

    def arrived_or_hinted() -> bool:
        hint = rec.run.diagnostics.get("input_hint", "")
        if "no cloud for 10 s" in hint:
            hinted.append(hint)
        return _received(rec) >= count or bool(hinted)

    try:  # to the driver's end: some clouds may arrive under load, then no silence is said
        def driver_done() -> bool:
            arrived_or_hinted()  # records a hint while the publisher is still there
            return driver.poll() is not None

        wait_for(driver_done, 60 + 2 * count, "the driver's end", node)
    finally:
        out, _ = driver.communicate(timeout=180)
    assert driver.returncode == 0, out
    received = _received(rec)
    print(f"{received} of {count} clouds arrived; hint: {hinted[:1]}")
    if received == 0:  # every cloud lost in transport: said in diagnostics and once in the log
        assert hinted and "make the driver's publisher reliable" in hinted[0]
        log = node.log_path.read_text(errors="replace").splitlines()
        assert len([ln for ln in log if "best-effort publisher(s) matched" in ln]) == 1
    assert node.stop() == 0


def test_auto_follows_publishers_that_come_and_go(start_node, graph):
    """Reliable and best-effort publishers in turn: the node re-subscribes each time and
    keeps running (the executor's threads never see a half-destroyed subscription)."""
    from plain_driver import cloud
    from rclpy.qos import qos_profile_sensor_data
    from ros_helpers import reliable
    from sensor_msgs.msg import PointCloud2

    node = start_node(merge(CHEAP, {}))
    rec = Recorder(graph.node, lockstep=False, probe=False)
    wait_ready(node, rec)
    msg = cloud(2000)
    for k in range(6):
        qos = reliable(10) if k % 2 == 0 else qos_profile_sensor_data
        want = "reliable" if k % 2 == 0 else "sensor_data"
        pub = graph.node.create_publisher(PointCloud2, "/points", qos)
        wait_for(lambda: rec.run.diagnostics.get("input_qos", "").endswith(want), 30,
                 f"the input to turn {want} ({rec.run.diagnostics.get('input_qos')})", node)
        msg.header.stamp.sec = k + 1
        pub.publish(msg)
        wait_for(lambda: int(rec.run.diagnostics.get("scans_received", 0)) >= k + 1, 30,
                 f"cloud {k + 1}", node)
        graph.node.destroy_publisher(pub)
    assert int(rec.run.diagnostics["input_qos_switches"]) >= 5
    assert node.stop() == 0
    assert "Traceback" not in node.log_path.read_text(errors="replace")
