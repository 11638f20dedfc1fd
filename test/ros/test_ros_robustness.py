"""Bad messages are counted and skipped; a burst faster than the node drops the oldest."""

import numpy as np
import pytest
from ros_helpers import FAST, merge, read_clouds, reliable, wait_ready, wait_until

from integer_ros.io.cloud import Cloud
from integer_ros.ros.msgs import cloud_to_msg
from integer_ros.ros.tools.harness import Recorder

pytestmark = pytest.mark.ros
NS = 1_000_000_000
BURST = 10


def _bad_messages(clouds):
    from sensor_msgs.msg import PointField

    empty = cloud_to_msg(Cloud(np.zeros((0, 3), np.float32), frame_id="velodyne"))
    nan_only = cloud_to_msg(Cloud(np.full((500, 3), np.nan, np.float32), frame_id="velodyne"))
    no_z = cloud_to_msg(clouds[0])
    no_z.fields = [f for f in no_z.fields if f.name != "z"]
    truncated = cloud_to_msg(clouds[0])
    truncated.data = bytes(truncated.data)[:1000]
    int_xyz = cloud_to_msg(clouds[0])
    for f in int_xyz.fields[:3]:
        f.datatype = PointField.INT32
    # finite points, but all inside data.min_range: nothing left to register
    too_close = cloud_to_msg(Cloud(np.random.default_rng(0).uniform(-1, 1, (2000, 3))
                                   .astype(np.float32), frame_id="velodyne"))
    return [empty, nan_only, no_z, truncated, int_xyz, too_close]


@pytest.mark.parametrize("pipeline", [False, True], ids=["serial", "pipelined"])
def test_bad_messages_and_a_burst_leave_the_node_running(sim_sequence, graph, start_node,
                                                         pipeline):
    """Also with node.pipeline: only the input queue drops (the oldest), every other scan
    of the burst is answered."""
    from sensor_msgs.msg import PointCloud2

    clouds, _ = read_clouds(sim_sequence)
    # reliable input, so that DDS delivers every message and the counts are exact; a
    # small work queue (the sensor_data default is exercised in test_ros_control.py)
    node = start_node(merge(FAST, {"node": {"qos": "reliable", "queue_size": 2,
                                            "diagnostics_period": 0.5,
                                            "pipeline": pipeline}}))
    pub = graph.node.create_publisher(PointCloud2, "/points", reliable())
    rec = Recorder(graph.node, lockstep=False, probe=False)
    wait_ready(node, rec, [pub])
    run = rec.run

    pub.publish(cloud_to_msg(clouds[0], stamp_ns=10 * NS))
    wait_until(lambda: 10 * NS in run.odometry, 60, "the first scan", node)
    bad = _bad_messages(clouds)
    for k, msg in enumerate(bad):
        msg.header.stamp.sec = 11 + k
        pub.publish(msg)
    pub.publish(cloud_to_msg(clouds[1], stamp_ns=20 * NS))  # still pairs with scan 0
    wait_until(lambda: 20 * NS in run.relative, 60, "the scan after the bad ones", node)
    wait_until(lambda: run.diagnostics.get("bad_messages") == str(len(bad)), 10,
               f"{len(bad)} bad messages counted", node)
    assert len(run.relative) == 1 and node.alive()
    assert run.diagnostics["worker_errors"] == "0"

    # a burst: 10 scans at once, each needs ~0.3 s; the queue holds 2
    stamps = [(30 + k) * NS for k in range(BURST)]
    for k, stamp in enumerate(stamps):
        pub.publish(cloud_to_msg(clouds[2 + k], stamp_ns=stamp))
    wait_until(lambda: stamps[-1] in run.relative, 90, "the newest scan of the burst", node)
    wait_until(lambda: int(run.diagnostics.get("dropped_scans", 0)) > 0, 10,
               "dropped scans to be reported", node)
    answered = [s for s in stamps if s in run.relative]
    dropped = int(run.diagnostics["dropped_scans"])
    assert len(answered) < BURST and dropped >= 1
    assert stamps[-1] in answered  # the newest survives: the oldest are dropped
    wait_until(lambda: run.diagnostics.get("queue_depth") == "0", 10, "an empty queue", node)
    assert len(answered) + int(run.diagnostics["dropped_scans"]) == BURST  # done or dropped
    assert run.diagnostics["queue_size"] == "2" and node.alive()
    assert node.stop() == 0
