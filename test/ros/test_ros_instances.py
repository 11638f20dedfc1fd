"""Two register nodes side by side (one per LiDAR), each in its namespace, over DDS.

Each node reads its own section of one params file (keyed by the full node name), hears
only its namespace's clouds and weights, reports under its full name in /diagnostics, and
takes the ``qos_overrides.*`` parameters given to it; an override that matches nothing is
refused at start.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from ros_helpers import merge, reliable, wait_for, wait_ready
from test_ros_default_qos import CHEAP

from integer_ros.ros.tools.harness import NodeProcess, Recorder

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parents[2]


def _params(tmp_path: Path) -> Path:
    front = merge(CHEAP, {"node": {"qos": "sensor_data"}})
    rear = merge(CHEAP, {"node": {"qos": "reliable"}})
    path = tmp_path / "two_lidars.yaml"
    path.write_text(yaml.safe_dump({
        "/front/register": {"ros__parameters": {
            **front,
            "qos_overrides": {"/front/points": {"subscription": {"reliability": "reliable"}},
                              "/front/register/path": {"publisher": {
                                  "reliability": "best_effort"}}}}},
        "/rear/register": {"ros__parameters": rear},
    }))
    return path


def _reliability(infos) -> set[str]:
    return {i.qos_profile.reliability.name for i in infos}


def test_two_namespaced_nodes_stay_apart(tmp_path, graph, ros_env):
    from plain_driver import cloud
    from sensor_msgs.msg import PointCloud2

    params = _params(tmp_path)
    nodes = {ns: NodeProcess(params, tmp_path / f"{ns}.log", ["-r", f"__ns:=/{ns}"],
                             env=ros_env) for ns in ("front", "rear")}
    try:
        recs = {ns: Recorder(graph.node, node_name=f"{ns}/register", lockstep=False,
                             probe=False) for ns in nodes}
        pub = graph.node.create_publisher(PointCloud2, "/front/points", reliable(10))
        for ns, rec in recs.items():
            wait_ready(nodes[ns], rec)
        wait_for(lambda: all(r.run.diagnostics for r in recs.values()), 30, "diagnostics")
        g = graph.node
        # weights: relative topic, resolved in each namespace
        for ns in nodes:
            assert g.get_subscriptions_info_by_topic(f"/{ns}/integer_ros/weights")
        assert not g.get_subscriptions_info_by_topic("/integer_ros/weights")
        # qos overrides applied on the front node only
        assert _reliability(g.get_subscriptions_info_by_topic("/front/points")) == {"RELIABLE"}
        assert _reliability(g.get_publishers_info_by_topic("/front/register/path")) == {
            "BEST_EFFORT"}
        for topic in ("/front/register/odometry", "/front/register/timing",
                      "/rear/register/path"):  # one topic's override stays on that topic
            assert _reliability(g.get_publishers_info_by_topic(topic)) == {"RELIABLE"}, topic
        assert recs["front"].run.diagnostics["input_qos"] == "/front/points overridden"
        assert recs["rear"].run.diagnostics["input_qos"] == "/rear/points reliable"
        # a cloud for the front LiDAR is odometry of the front node only
        msg = cloud(5000)
        msg.header.stamp.sec = 7
        wait_for(lambda: pub.get_subscription_count() > 0, 30, "the front subscription")
        pub.publish(msg)
        wait_for(lambda: recs["front"].run.odometry, 60, "front odometry", nodes["front"])
        wait_for(lambda: recs["front"].run.diagnostics.get("scans_received") == "1", 10,
                 "front diagnostics")
        assert recs["rear"].run.diagnostics["scans_received"] == "0"
        assert not recs["rear"].run.odometry
    finally:
        codes = {ns: p.stop() for ns, p in nodes.items()}
    assert codes == {"front": 0, "rear": 0}


def test_a_qos_override_that_matches_nothing_is_refused(tmp_path, ros_env):
    params = tmp_path / "typo.yaml"
    params.write_text(yaml.safe_dump({"register": {"ros__parameters": {
        **CHEAP, "qos_overrides": {"/pionts": {"subscription": {"depth": 3}}}}}}))
    proc = subprocess.run([sys.executable, "-m", "integer_ros", "register", "--ros-args",
                           "--params-file", str(params)], env=ros_env, cwd=ROOT,
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("register: error:")]
    assert len(lines) == 1 and "qos_overrides./pionts.subscription.depth" in lines[0], \
        proc.stderr[-2000:]
    assert "qos_overrides./register/odometry.publisher.depth" in lines[0]
