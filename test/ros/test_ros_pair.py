"""Pair mode: two topics, stamps jittered within node.pair_slop, paired by the node."""

import numpy as np
import pytest
from ros_helpers import FAST, errors_vs_truth, merge, read_clouds, reliable, wait_ready, wait_until

from integer_ros.geometry import invert
from integer_ros.ros.msgs import cloud_to_msg, matrix_from_pose
from integer_ros.ros.tools.harness import Recorder

pytestmark = pytest.mark.ros
NS = 1_000_000_000
PAIRS = 6


# FPFH, and the node's own network (coarse50, one torch thread): a pair's two scans are
# then described at once on two threads (model.parallel_pair)
PATHS = {"fpfh": FAST, "learned": {"matching": {"num_samples": 1000},
                                   "data": {"max_range": 100.0}}}


@pytest.mark.parametrize("path", sorted(PATHS))
def test_pair_mode_registers_each_source_onto_its_jittered_target(sim_sequence, graph,
                                                                   start_node, path):
    from sensor_msgs.msg import PointCloud2

    clouds, T_world = read_clouds(sim_sequence)
    node = start_node(merge(PATHS[path], {"node": {"mode": "pair", "pair_slop": 0.05,
                                                   "qos": "reliable", "queue_size": 20}}))
    src_pub = graph.node.create_publisher(PointCloud2, "/source_points", reliable())
    tgt_pub = graph.node.create_publisher(PointCloud2, "/target_points", reliable())
    rec = Recorder(graph.node, lockstep=False, probe=False)
    wait_ready(node, rec, [src_pub, tgt_pub])

    rng = np.random.default_rng(3)
    base = 1_700_000_000 * NS
    expected = {}
    for k in range(PAIRS):
        # source: scan 2k+2 (2 m ahead), target: scan 2k, stamps up to 30 ms apart
        stamp = base + k * NS
        src_stamp = stamp + int(rng.uniform(-0.015, 0.015) * NS)
        tgt_stamp = stamp + int(rng.uniform(-0.015, 0.015) * NS)
        expected[src_stamp] = invert(T_world[2 * k]) @ T_world[2 * k + 2]
        msgs = [(src_pub, cloud_to_msg(clouds[2 * k + 2], stamp_ns=src_stamp)),
                (tgt_pub, cloud_to_msg(clouds[2 * k], stamp_ns=tgt_stamp))]
        if k % 2:
            msgs.reverse()  # either topic may arrive first
        for pub, msg in msgs:
            pub.publish(msg)
    # a target nobody pairs with (0.5 s away from any source)
    tgt_pub.publish(cloud_to_msg(clouds[0], stamp_ns=base + PAIRS * NS + NS // 2))
    wait_until(lambda: len(rec.run.relative) >= PAIRS, 90, f"{PAIRS} pair results", node)

    assert set(rec.run.relative) == set(expected)  # stamped with the source scan's stamp
    for stamp, ans in rec.run.relative.items():
        rre, rte = errors_vs_truth(matrix_from_pose(ans.msg.pose.pose), expected[stamp])
        assert rte < 0.3 and rre < 1.0, (stamp, rte, rre)
    assert not rec.run.odometry  # pair mode does not chain
    wait_until(lambda: rec.run.diagnostics.get("registrations") == str(PAIRS), 10,
               "diagnostics", node)
    src_pub.publish(cloud_to_msg(clouds[1], stamp_ns=base + (PAIRS + 2) * NS))  # flushes it
    wait_until(lambda: rec.run.diagnostics.get("unpaired_messages") == "1", 10,
               "the unpaired target to be counted", node)
    assert node.alive()
