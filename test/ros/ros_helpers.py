"""Plain helpers of the ROS tests (fixtures are in conftest.py)."""

from __future__ import annotations

import re
import sys
import time
from pathlib import Path

import numpy as np

from integer_ros.ros.tools.harness import NodeProcess, Recorder, RosGraph, wait_until

FRAMES = 21  # 20 consecutive pairs: 95% allows one failure
# Small enough for 2 shared CPU cores: FPFH + SC2-PCR on ~24k-point VLP-16 scans takes
# ~0.3 s a pair with 1000 samples (5000, the default, takes ~3.5 s and is as accurate here).
# FPFH, 1000 samples, and the CLI's 100 m range: the sparse simulated VLP-16 of these tests
# drifts 2.36 m over its 20 pairs at the node's 40 m against 1.81 m at 100 m
FAST = {"matching": {"num_samples": 1000}, "model": {"checkpoint": "none"},
        "data": {"max_range": 100.0}}
NODE_READY_S = 120.0


def ros2_run(executable: str) -> list[str]:
    """The command `ros2 run integer_ros EXECUTABLE` runs: the console-script entry point
    that setup.py installs into lib/integer_ros under colcon (a plain pip install does not
    put it on PATH), called as that script calls it."""
    setup = (Path(__file__).resolve().parents[2] / "setup.py").read_text()
    module, func = re.search(rf'"{executable} = ([\w.]+):(\w+)"', setup).groups()
    return [sys.executable, "-c", f"import sys; from {module} import {func}; sys.exit({func}())"]


def merge(base: dict, extra: dict) -> dict:
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    for k, v in extra.items():
        out[k] = merge(out.get(k, {}), v) if isinstance(v, dict) else v
    return out


def wait_ready(node: NodeProcess, recorder: Recorder, publishers=()) -> None:
    """Until the node subscribes to ``publishers`` and its outputs reach ``recorder``."""
    wait_until(lambda: recorder.outputs_matched()
               and all(p.get_subscription_count() > 0 for p in publishers),
               NODE_READY_S, "the register node", node)
    time.sleep(0.5)  # the writer side matched first; let the reader side match too


def wait_for(cond, timeout: float, what: str, node: NodeProcess | None = None) -> None:
    wait_until(cond, timeout, what, node)


def read_clouds(seq_dir: Path) -> list:
    from integer_ros.io.kitti import open_sequence

    seq = open_sequence(seq_dir)
    return [seq.read(i) for i in range(len(seq))], seq.poses


def reliable(depth: int = 100):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def call_service(graph: RosGraph, srv_type, name: str, request=None, timeout: float = 30.0):
    client = graph.node.create_client(srv_type, name)
    try:
        assert client.wait_for_service(timeout_sec=timeout), f"service {name} not available"
        future = client.call_async(request or srv_type.Request())
        deadline = time.monotonic() + timeout
        while not future.done():
            assert time.monotonic() < deadline, f"service {name} did not answer"
            time.sleep(0.02)
        return future.result()
    finally:
        graph.node.destroy_client(client)


def set_remote_parameter(graph: RosGraph, node: str, name: str, value) -> bool:
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    req = SetParameters.Request()
    req.parameters = [Parameter(name, value=value).to_parameter_msg()]
    res = call_service(graph, SetParameters, f"/{node}/set_parameters", req)
    return bool(res.results[0].successful)


def errors_vs_truth(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    from integer_ros.geometry import transform_errors

    return transform_errors(T_est, T_gt)
