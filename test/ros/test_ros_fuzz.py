"""The fuzz corpus over DDS: the node never crashes, counts every bad message, goes on."""

import numpy as np
import pytest
from ros_helpers import FAST, merge, read_clouds, reliable, wait_ready, wait_until
from test_ros_adapt import start_weights  # noqa: F401 - the fixture

from integer_ros.errors import CloudFormatError
from integer_ros.io.pc2_fuzz import corpus
from integer_ros.io.pointcloud2 import cloud_from_msg
from integer_ros.ros.msgs import cloud_to_msg
from integer_ros.ros.tools.harness import Recorder

pytestmark = pytest.mark.ros
NS = 1_000_000_000
N_MESSAGES = 300
CHUNK = 50


def _to_ros(case, sec):
    """The duck-typed case as a sensor_msgs/PointCloud2, or None if ROS cannot carry it."""
    from sensor_msgs.msg import PointCloud2, PointField

    m = case.msg
    sizes = [m.height, m.width, m.point_step, m.row_step]
    if min(sizes + [v for f in m.fields for v in (f.offset, f.count)]) < 0 or \
            max(sizes) >= 2**32 or any(not 0 <= f.datatype < 256 for f in m.fields):
        return None  # uint32 / uint8 in ROS (rclpy checks only at publish)
    try:
        msg = PointCloud2(height=m.height, width=m.width, is_bigendian=bool(m.is_bigendian),
                          point_step=m.point_step, row_step=m.row_step, is_dense=False,
                          fields=[PointField(name=f.name, offset=f.offset, datatype=f.datatype,
                                             count=f.count) for f in m.fields])
        msg.data = bytes(m.data)
    except (AssertionError, ValueError, TypeError):
        return None  # e.g. a negative offset: uint32 in ROS
    msg.header.frame_id = "velodyne"
    msg.header.stamp.sec = sec
    return msg


def _is_bad(msg) -> bool:
    """What the node must count as a bad message: undecodable, or no finite point."""
    with np.errstate(all="ignore"):
        try:
            return len(cloud_from_msg(msg)) == 0
        except CloudFormatError:
            return True


def _too_sparse(msgs) -> int:
    """Decodable messages with too few keypoints to register, by the node's registrator."""
    from integer_ros.config import RegisterNodeConfig, from_dict
    from integer_ros.registration.registrator import Registrator
    from integer_ros.ros.register_node import MIN_SAMPLES

    reg = Registrator(from_dict(RegisterNodeConfig, FAST))
    with np.errstate(all="ignore"):
        return sum(len(reg.describe(cloud_from_msg(m).points).sample) < MIN_SAMPLES
                   for m in msgs)


def test_fuzz_corpus_through_the_register_node(sim_sequence, graph, start_node):
    from sensor_msgs.msg import PointCloud2

    clouds, _ = read_clouds(sim_sequence)
    node = start_node(merge(FAST, {"node": {"qos": "reliable", "queue_size": 2,
                                            "diagnostics_period": 0.5}}))
    pub = graph.node.create_publisher(PointCloud2, "/points", reliable(1000))
    rec = Recorder(graph.node, lockstep=False, probe=False)
    wait_ready(node, rec, [pub])
    run = rec.run

    pub.publish(cloud_to_msg(clouds[0], stamp_ns=10 * NS))
    wait_until(lambda: 10 * NS in run.odometry, 60, "the first scan", node)
    msgs = [m for m in (_to_ros(c, 100 + k) for k, c in enumerate(
        corpus(N_MESSAGES, seed=88, ros_only=True))) if m is not None]
    expected_bad = sum(_is_bad(m) for m in msgs)
    assert len(msgs) >= N_MESSAGES * 0.9 and expected_bad >= len(msgs) // 3
    for start in range(0, len(msgs), CHUNK):
        for m in msgs[start:start + CHUNK]:
            pub.publish(m)
        received = 1 + min(start + CHUNK, len(msgs))  # the first scan, then the corpus
        wait_until(lambda r=received: int(run.diagnostics.get("scans_received", 0)) >= r,
                   30, f"{received} messages received", node)
        assert node.alive(), node.log_tail()

    # decode failures are counted at once; a decodable scan with too few points in range is
    # counted when the worker reaches it, unless the small queue dropped it first
    decodable = len(msgs) - expected_bad
    wait_until(lambda: int(run.diagnostics.get("bad_messages", 0)) >= expected_bad, 15,
               f"{expected_bad} bad messages counted", node)
    wait_until(lambda: run.diagnostics.get("queue_depth") == "0", 60, "an empty queue", node)
    # exactly the undecodable ones plus the decodable ones the node's own describe finds
    # too sparse, less those the queue dropped before the worker reached them
    sparse = _too_sparse([m for m in msgs if not _is_bad(m)])
    bad, dropped = int(run.diagnostics["bad_messages"]), int(run.diagnostics["dropped_scans"])
    assert sparse < decodable
    assert expected_bad + sparse - dropped <= bad <= expected_bad + sparse, (
        bad, expected_bad, sparse, dropped)
    # good scans after the storm are processed normally: the first re-anchors the
    # odometry on itself (its pair with the last fuzz cloud is not trusted), the second
    # registers onto it and is chained into odometry
    converged = int(run.diagnostics["converged"])
    for k in (1, 2):
        pub.publish(cloud_to_msg(clouds[k], stamp_ns=(2000 + k) * NS))
        wait_until(lambda s=(2000 + k) * NS: s in run.relative, 60, f"good scan {k}", node)
    wait_until(lambda: 2002 * NS in run.odometry, 10, "odometry of the second good scan", node)
    wait_until(lambda: int(run.diagnostics["converged"]) > converged, 10, "a converged pair",
               node)
    assert run.diagnostics["worker_errors"] == "0" and node.alive()
    assert node.stop() == 0


def test_fuzz_corpus_through_the_adapt_node(graph, ros_env, tmp_path, start_weights):
    """The adapt node's intake thread counts every bad message and buffers the rest."""
    from sensor_msgs.msg import PointCloud2
    from test_ros_adapt import READY_S, TINY, AdaptProcess, Diag

    params = merge(TINY, {"model": {"checkpoint": str(start_weights)},
                          "adapt": {"out_dir": str(tmp_path / "out"), "min_scans": 1000,
                                    "buffer_max_scans": 1000},  # no training: intake only
                          "node": {"qos": "reliable", "reliable_depth": 1000}})
    adapt = AdaptProcess(params, tmp_path / "adapt.log", ros_env)
    try:
        diag = Diag(graph, adapt)
        diag.until(lambda v: True, "the adapt node", READY_S)
        pub = graph.node.create_publisher(PointCloud2, "/points", reliable(1000))
        wait_until(lambda: pub.get_subscription_count() >= 1, 30, "its subscription", adapt)
        msgs = [m for m in (_to_ros(c, 100 + k) for k, c in enumerate(
            corpus(N_MESSAGES, seed=89, ros_only=True))) if m is not None]
        expected_bad = sum(_is_bad(m) for m in msgs)  # at least: also none in range
        for m in msgs:
            pub.publish(m)
        d = diag.until(lambda v: int(v["scans_received"]) == len(msgs)
                       and v["intake_waiting"] == "0", "the whole corpus taken in")
        d = diag.fresh()  # the last scan's outcome is in
        bad, kept = int(d["bad_messages"]), int(d["buffer_scans"])
        print(f"{len(msgs)} messages: {bad} bad (decoder: {expected_bad}), {kept} buffered")
        assert bad >= expected_bad and kept >= 1 and bad + kept == len(msgs)
        assert d["intake_dropped"] == "0" and d["worker_errors"] == "0" and adapt.alive()
        assert adapt.stop() == 0
        assert "Traceback" not in adapt.log_path.read_text()
    finally:
        if adapt.alive():
            adapt.stop()
