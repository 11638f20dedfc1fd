"""The bundled weights in the live register node, over DDS, on real KITTI scans.

Five consecutive real HDL-64E scans (../shared/data/kitti_real_11, ~0.75 m apart, no
ground truth) go through a register node with ``model.checkpoint: default``; each
published relative pose must be within 0.3 m / 1 deg of the suite's pose-free reference,
point-to-plane ICP between consecutive scans (integer_ros.evaluation.icp_agreement,
which test_fpfh.py also checks against RANSAC on these scans).
"""

from pathlib import Path

import numpy as np
import pytest
from ros_helpers import errors_vs_truth, reliable, wait_ready, wait_until

from integer_ros.ros.tools.harness import Recorder

KITTI = Path(__file__).resolve().parents[3] / "shared" / "data" / "kitti_real_11" / "velodyne"
pytestmark = [pytest.mark.ros,
              pytest.mark.skipif(not KITTI.is_dir(), reason=f"real KITTI scans not at {KITTI}")]
NS = 1_000_000_000
N = 5


def test_bundled_weights_over_dds_agree_with_icp_on_real_scans(graph, start_node):
    from sensor_msgs.msg import PointCloud2

    from integer_ros.evaluation.icp_agreement import icp_chain
    from integer_ros.io.cloud import Cloud
    from integer_ros.ros.msgs import cloud_to_msg, matrix_from_pose

    scans = [np.fromfile(KITTI / f"{i:06d}.bin", np.float32).reshape(-1, 4) for i in range(N)]
    ref = icp_chain([s[:, :3] for s in scans], max_gap=1)
    node = start_node({"model": {"checkpoint": "default"},
                       "node": {"qos": "reliable", "queue_size": N}})
    pub = graph.node.create_publisher(PointCloud2, "/points", reliable(N))
    rec = Recorder(graph.node, lockstep=False, probe=False)
    wait_ready(node, rec, [pub])
    run = rec.run
    for i, s in enumerate(scans):
        pub.publish(cloud_to_msg(Cloud(s[:, :3].copy(), s[:, 3].copy()), stamp_ns=(i + 1) * NS))
        wait_until(lambda t=(i + 1) * NS: t in run.odometry, 300, f"the odometry of scan {i}",
                   node)
    wait_until(lambda: len(run.relative) == N - 1, 60, "every relative pose", node)
    errors = []
    for j in range(1, N):
        T = matrix_from_pose(run.relative[(j + 1) * NS].msg.pose.pose)  # T_(j-1)_j
        errors.append(errors_vs_truth(T, ref.T[(j - 1, j)]))
    assert all(rre < 1.0 and rte < 0.3 for rre, rte in errors), errors
    wait_until(lambda: rec.diagnostics_count > 0, 30, "diagnostics", node)
    assert run.diagnostics["method"] == "auto", run.diagnostics
    assert run.diagnostics["worker_errors"] == "0"
    assert node.stop() == 0
