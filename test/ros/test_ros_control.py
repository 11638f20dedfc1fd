"""Services, weight hot-swap, parameters at start and the exit codes of the node."""

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from ros_helpers import (
    FAST,
    call_service,
    merge,
    read_clouds,
    reliable,
    ros2_run,
    set_remote_parameter,
    wait_ready,
    wait_until,
)

from integer_ros.ros.msgs import cloud_to_msg, matrix_from_pose
from integer_ros.ros.tools.harness import Recorder

pytestmark = pytest.mark.ros
ROOT = Path(__file__).resolve().parents[2]
NS = 1_000_000_000


def _random_checkpoint(path: Path, seed: int) -> Path:
    import torch

    from integer_ros.config import ModelConfig
    from integer_ros.model.backbone import ResUNet
    from integer_ros.model.checkpoint import save_checkpoint

    torch.manual_seed(seed)
    return save_checkpoint(path, ResUNet(ModelConfig()), ModelConfig())


def test_reset_reload_and_announced_weights(sim_sequence, graph, start_node, tmp_path):
    from sensor_msgs.msg import PointCloud2
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from integer_ros.model.checkpoint import checkpoint_id

    good = _random_checkpoint(tmp_path / "good.pt", 0)
    newer = _random_checkpoint(tmp_path / "newer.pt", 1)
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(good.read_bytes()[:5000])  # a truncated copy
    clouds, _ = read_clouds(sim_sequence)
    node = start_node(merge(FAST, {"node": {"qos": "reliable", "queue_size": 10}}))
    pub = graph.node.create_publisher(PointCloud2, "/points", reliable())
    weights = graph.node.create_publisher(String, "/integer_ros/weights", reliable(1))
    rec = Recorder(graph.node, lockstep=False, probe=False)
    wait_ready(node, rec, [pub])
    run = rec.run

    def scan(i: int, t: int) -> int:
        pub.publish(cloud_to_msg(clouds[i], stamp_ns=t * NS))
        wait_until(lambda: t * NS in run.odometry or t * NS in run.relative, 60,
                   f"the answer to scan {i}", node)
        # ~/relative_pose goes out just before ~/odometry: give the second a moment
        deadline = time.monotonic() + 5.0
        while t * NS not in run.odometry and time.monotonic() < deadline:
            time.sleep(0.02)
        return t * NS

    def diag(key: str) -> str:
        seen = rec.diagnostics_count
        wait_until(lambda: rec.diagnostics_count > seen + 1, 10, "fresh diagnostics", node)
        return run.diagnostics[key]

    scan(0, 100)
    s1 = scan(1, 101)
    assert s1 in run.relative
    far = matrix_from_pose(run.odometry[s1].msg.pose.pose)[:3, 3]
    assert np.linalg.norm(far) > 0.5

    res = call_service(graph, Trigger, "/register/reset")
    assert res.success and "reset" in res.message
    s2 = scan(2, 102)  # a new trajectory: identity, no pair
    assert s2 not in run.relative
    assert np.allclose(matrix_from_pose(run.odometry[s2].msg.pose.pose), np.eye(4))

    # a corrupt file is refused; the node keeps its method and keeps running
    assert set_remote_parameter(graph, "register", "model.checkpoint", str(corrupt))
    res = call_service(graph, Trigger, "/register/reload_weights")
    assert not res.success and "refused" in res.message and "keeping fpfh" in res.message
    assert diag("method") == "fpfh" and run.diagnostics["weights_reload_failures"] == "1"
    # a good one is validated and swapped in
    assert set_remote_parameter(graph, "register", "model.checkpoint", str(good))
    res = call_service(graph, Trigger, "/register/reload_weights")
    assert res.success, res.message
    assert diag("method") == "auto" and run.diagnostics["model_id"] == checkpoint_id(good)
    # the keyframe (described with FPFH) is described again with the new weights
    s3 = scan(3, 103)
    assert s3 in run.relative and int(diag("redescribed_scans")) >= 1

    # the adapt node's announcement: hot swap, and a bad announcement changes nothing
    weights.publish(String(data=str(newer)))
    wait_until(lambda: rec.run.diagnostics.get("model_id") == checkpoint_id(newer), 30,
               "the announced weights", node)
    weights.publish(String(data=str(corrupt)))
    wait_until(lambda: rec.run.diagnostics.get("weights_reload_failures") == "2", 30,
               "the corrupt announcement to be refused", node)
    assert run.diagnostics["model_id"] == checkpoint_id(newer)
    s4 = scan(4, 104)
    assert s4 in run.relative and node.alive()
    assert node.stop() == 0


def test_params_file_start_sensor_data_input_and_ctrl_c_exit_zero(sim_sequence, graph,
                                                                 start_node):
    from rcl_interfaces.srv import GetParameters
    from sensor_msgs.msg import PointCloud2

    node = start_node(None, "--params-file", str(ROOT / "config" / "register.yaml"),
                      "-p", "model.checkpoint:=none", "-p", "matching.num_samples:=1000",
                      "-p", "node.odom_frame:=map_odom", "-p", "node.executor_threads:=3",
                      "-r", "points:=/velodyne_points")
    pub = graph.node.create_publisher(PointCloud2, "/velodyne_points", reliable())
    rec = Recorder(graph.node, lockstep=False, probe=False)
    wait_ready(node, rec, [pub])
    req = GetParameters.Request(names=["sc2pcr.inlier_threshold", "node.odom_frame",
                                       "node.qos"])
    values = call_service(graph, GetParameters, "/register/get_parameters", req).values
    assert values[0].double_value == 0.6 and values[1].string_value == "map_odom"
    assert values[2].string_value == "auto"
    # the default input (auto: best effort until it sees the publishers) hears a reliable
    # publisher (a driver or the player)
    clouds, _ = read_clouds(sim_sequence)
    for k in range(3):
        pub.publish(cloud_to_msg(clouds[k], stamp_ns=(200 + k) * NS))
        time.sleep(0.3)
    wait_until(lambda: len(rec.run.relative) >= 1, 60, "a relative pose", node)
    assert all(a.msg.header.frame_id == "velodyne" for a in rec.run.relative.values())
    assert all(a.msg.header.frame_id == "map_odom" for a in rec.run.odometry.values())
    assert node.stop() == 0
    assert "callbacks run on a MultiThreadedExecutor of 3 threads" in node.log_path.read_text()


def test_sigterm_finishes_the_scan_in_progress_and_exits_zero(sim_sequence, graph,
                                                             start_node):
    """The registration loop runs in the main thread (ros/spin.py): SIGTERM, as launch
    and systemd send it, stops it after its scan; the pose of that scan still goes out."""
    import signal

    from sensor_msgs.msg import PointCloud2

    # the three scans go out at once: a queue of one may keep only the last (the default
    # drop policy), which has no pair
    node = start_node(merge(FAST, {"node": {"qos": "reliable", "queue_size": 10}}))
    pub = graph.node.create_publisher(PointCloud2, "/points", reliable())
    rec = Recorder(graph.node, lockstep=False, probe=False)
    wait_ready(node, rec, [pub])
    clouds, _ = read_clouds(sim_sequence)
    for k in range(3):
        pub.publish(cloud_to_msg(clouds[k], stamp_ns=(300 + k) * NS))
    wait_until(lambda: len(rec.run.relative) >= 1, 60, "a relative pose", node)
    assert node.stop(sig=signal.SIGTERM) == 0
    log = node.log_path.read_text(errors="replace")
    assert "Traceback" not in log, log[-2000:]
    assert "callbacks run on a SingleThreadedExecutor" in log  # node.executor_threads: 1


@pytest.mark.parametrize("cmd", [
    [sys.executable, "-m", "integer_ros", "register"],
    ros2_run("register"),
])
def test_bad_parameter_value_exits_2_with_one_line(cmd, ros_env):
    proc = subprocess.run(cmd + ["--ros-args", "--params-file",
                                 str(ROOT / "config" / "register.yaml"),
                                 "-p", "node.queue_size:=0"],
                          env=ros_env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.strip().splitlines() if ln]
    assert lines == ["register: error: node queue sizes must be >= 1"], proc.stderr
