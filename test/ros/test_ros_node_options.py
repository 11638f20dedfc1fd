"""Node options seen from outside: the keyframe policy and node.watch_weights=false."""

import time

import numpy as np
import pytest
from ros_helpers import FAST, errors_vs_truth, merge, read_clouds, reliable, wait_ready, wait_until

from integer_ros.geometry import invert
from integer_ros.ros.msgs import cloud_to_msg, matrix_from_pose
from integer_ros.ros.tools.harness import Recorder

pytestmark = pytest.mark.ros
NS = 1_000_000_000


def test_keyframe_distance_registers_scans_to_the_keyframe(sim_sequence, graph, start_node):
    """keyframe_distance 1.5 m on scans 1 m apart: scan 1 registers to scan 0, scan 2 (2 m
    from it) too and becomes the keyframe, and so on: relative poses of 1, 2, 1, 2, 1 m,
    each the true keyframe-to-scan motion (without the policy every one is 1 m)."""
    from sensor_msgs.msg import PointCloud2

    clouds, T_world = read_clouds(sim_sequence)
    node = start_node(merge(FAST, {"matching": {"num_samples": 2500},
                                   "node": {"qos": "reliable", "queue_size": 10,
                                            "keyframe_distance": 1.5}}))
    pub = graph.node.create_publisher(PointCloud2, "/points", reliable())
    rec = Recorder(graph.node, lockstep=False, probe=False)
    wait_ready(node, rec, [pub])
    run = rec.run
    pub.publish(cloud_to_msg(clouds[0], stamp_ns=NS))
    wait_until(lambda: NS in run.odometry, 120, "the odometry of scan 0", node)
    for i in range(1, 6):
        pub.publish(cloud_to_msg(clouds[i], stamp_ns=(i + 1) * NS))
        wait_until(lambda t=(i + 1) * NS: t in run.relative, 120,
                   f"the relative pose of scan {i}", node)
    keyframe_of = {1: 0, 2: 0, 3: 2, 4: 2, 5: 4}
    for j, kf in keyframe_of.items():
        T = matrix_from_pose(run.relative[(j + 1) * NS].msg.pose.pose)
        rre, rte = errors_vs_truth(T, invert(T_world[kf]) @ T_world[j])
        assert rte < 0.3 and rre < 1.0, (j, kf, rre, rte)
        assert abs(np.linalg.norm(T[:3, 3]) - (j - kf) * 1.0) < 0.3, (j, T[:3, 3])
    assert node.stop() == 0


def _random_checkpoint(path, seed):
    import torch

    from integer_ros.config import ModelConfig
    from integer_ros.model.backbone import ResUNet
    from integer_ros.model.checkpoint import save_checkpoint

    torch.manual_seed(seed)
    return save_checkpoint(path, ResUNet(ModelConfig()), ModelConfig())


@pytest.mark.parametrize("watch", [True, False])
def test_watch_weights_false_ignores_announcements(graph, start_node, tmp_path, watch):
    """With node.watch_weights false the node neither subscribes to the announcement topic
    nor swaps weights when a valid checkpoint is announced; with true it does both."""
    from std_msgs.msg import String

    from integer_ros.model.checkpoint import checkpoint_id

    good = _random_checkpoint(tmp_path / "announced.pt", 3)
    node = start_node(merge(FAST, {"node": {"qos": "reliable", "watch_weights": watch,
                                            "diagnostics_period": 0.5}}))
    announce = graph.node.create_publisher(String, "/integer_ros/weights", reliable(1))
    rec = Recorder(graph.node, lockstep=False, probe=False)
    wait_ready(node, rec)
    wait_until(lambda: rec.diagnostics_count > 0, 30, "diagnostics", node)
    assert rec.run.diagnostics["method"] == "fpfh"
    subscribed = graph.node.count_subscribers("/integer_ros/weights")
    assert subscribed == (1 if watch else 0)
    if watch:
        wait_until(lambda: announce.get_subscription_count() > 0, 30, "the announcement topic")
    announce.publish(String(data=str(good)))
    if watch:
        wait_until(lambda: rec.run.diagnostics.get("model_id") == checkpoint_id(good), 60,
                   "the announced weights", node)
        assert rec.run.diagnostics["method"] == "auto"  # the default method, with weights
    else:
        time.sleep(5.0)  # ten diagnostics periods: time enough for a swap to show
        seen = rec.diagnostics_count
        wait_until(lambda: rec.diagnostics_count > seen, 10, "fresh diagnostics", node)
        assert rec.run.diagnostics["method"] == "fpfh"
        assert rec.run.diagnostics.get("model_id") != checkpoint_id(good)
        assert rec.run.diagnostics.get("weights_reload_failures", "0") == "0"
    assert node.stop() == 0
