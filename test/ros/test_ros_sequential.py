"""A converted bag replayed by the player (a process) into the register node (a process).

Default method (learned, no weights: the FPFH fallback), use_sim_time with /clock from the
player; the published relative poses are checked against the bag's ground truth.
"""

import subprocess
import sys

import numpy as np
import pytest
from ros_helpers import FAST, FRAMES, errors_vs_truth, merge, wait_ready, wait_until

from integer_ros.geometry import invert
from integer_ros.ros.msgs import covariance_from_msg, matrix_from_pose
from integer_ros.ros.tools.harness import Recorder

pytestmark = pytest.mark.ros
# The node's registrator (FAST: FPFH, 1000 samples) chained offline over the same 20
# pairs drifts 1.813 m over 21.4 m, and so does the live node (seeded, the same poses);
# the bound allows 0.19 m more, and the odometry must also be exactly the chain of the
# published relative poses.
DRIFT_M = 2.0


@pytest.mark.parametrize("pipeline", [False, True], ids=["serial", "pipelined"])
def test_replayed_bag_gives_relative_poses_and_odometry_matching_ground_truth(
        sim_bag, ground_truth, graph, start_node, ros_env, tmp_path, pipeline):
    """node.pipeline describes the next scan in a second thread: the same poses, and the
    odometry still chains them in stamp order (a scan registered out of turn breaks it)."""
    params = merge(FAST, {"node": {"qos": "reliable", "queue_size": 50, "pipeline": pipeline},
                          "use_sim_time": True})
    node = start_node(params)
    from nav_msgs.msg import Path

    paths = []
    graph.node.create_subscription(Path, "/register/path", paths.append, 10)
    rec = Recorder(graph.node, lockstep=False, probe=False)
    wait_ready(node, rec)
    wait_until(lambda: graph.node.count_subscribers("/points") > 0, 60, "the node's /points "
               "subscription", node)
    player = subprocess.run(
        [sys.executable, "-m", "integer_ros", "play", str(sim_bag), "--clock", "50",
         "--topics", "/points", "--qos", "reliable", "--wait-for-subscribers", "1",
         "--quiet"], env=ros_env, capture_output=True, text=True, timeout=120)
    assert player.returncode == 0, player.stderr
    run = rec.run
    # relative poses and odometry are two topics: one may arrive after the other (CI once
    # asserted with 20 of 21 odometry messages in)
    wait_until(lambda: len(run.relative) >= FRAMES - 1 and len(run.odometry) >= FRAMES, 300,
               "20 relative poses and 21 odometry messages", node)

    stamps, T_world = ground_truth
    index = {int(s): i for i, s in enumerate(stamps)}
    ok = 0
    for stamp, ans in run.relative.items():
        j = index[stamp]
        assert ans.msg.header.frame_id == "velodyne"  # the sensor frame of the scans
        rre, rte = errors_vs_truth(matrix_from_pose(ans.msg.pose.pose),
                                   invert(T_world[j - 1]) @ T_world[j])
        converged = covariance_from_msg(ans.msg)[0, 0] < 1.0
        ok += rte < 0.3 and rre < 1.0 and converged
    assert ok >= 0.95 * (FRAMES - 1), f"only {ok} of {FRAMES - 1} pairs within 0.3 m / 1 deg"

    # odometry: odom = the first scan's frame; each converged scan's odometry is the
    # previous odometry times its published relative pose (no other motion creeps in)
    assert len(run.odometry) == FRAMES
    chained = 0
    for j in range(1, FRAMES):
        rel = run.relative.get(int(stamps[j]))
        if rel is None or covariance_from_msg(rel.msg)[0, 0] >= 1.0:
            continue
        prev = matrix_from_pose(run.odometry[int(stamps[j - 1])].msg.pose.pose)
        here = matrix_from_pose(run.odometry[int(stamps[j])].msg.pose.pose)
        np.testing.assert_allclose(here, prev @ matrix_from_pose(rel.msg.pose.pose),
                                   atol=1e-5, err_msg=f"scan {j}")
        chained += 1
    assert chained >= 0.95 * (FRAMES - 1)
    last = run.odometry[int(stamps[-1])].msg
    assert last.header.frame_id == "odom" and last.child_frame_id == "velodyne"
    T_gt = invert(T_world[0]) @ T_world[-1]
    drift = np.linalg.norm(matrix_from_pose(last.pose.pose)[:3, 3] - T_gt[:3, 3])
    print(f"odometry drift {drift:.3f} m over {np.linalg.norm(T_gt[:3, 3]):.1f} m")
    assert drift < DRIFT_M, f"drift {drift:.3f} m over {np.linalg.norm(T_gt[:3, 3]):.1f} m"
    assert last.twist.twist.linear.x == pytest.approx(10.0, abs=2.0)  # ~10 m/s forward
    wait_until(lambda: paths and len(paths[-1].poses) == FRAMES, 10, "the full path", node)
    assert paths[-1].header.frame_id == "odom"

    # use_sim_time: the node's clock follows the player's /clock (bag epoch 2020)
    wait_until(lambda: rec.diagnostics_count > 0, 30, "diagnostics", node)
    d = rec.run.diagnostics
    assert d["method"] == "fpfh" and d["dropped_scans"] == "0"
    assert abs(float(d["stamp_age_receive_ms_median"])) < 2000.0
    assert node.stop() == 0  # SIGINT: a clean exit
