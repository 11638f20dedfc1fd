"""Fixtures for the ROS tests: a simulated sequence and bag, a node process, a graph.

Everything runs over real DDS on loopback (test/conftest.py sets
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a random ROS_DOMAIN_ID at import; the same
values are asserted here) with the shipped shared-memory Fast DDS profile.
"""

from __future__ import annotations

import os
import random
from pathlib import Path

import pytest
from ros_support import import_ros

import_ros("rclpy")  # a skip only where INTEGER_ROS_REQUIRE_ROS is unset

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # never leave loopback
os.environ.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(1, 200)))

from ros_helpers import FRAMES  # noqa: E402

from integer_ros.ros.tools.harness import NodeProcess, RosGraph, ros_environment  # noqa: E402


@pytest.fixture(scope="session")
def sim_sequence(tmp_path_factory) -> Path:
    """21 VLP-16 scans of the simulator's procedural town, 1 m apart (10 m/s at 10 Hz)."""
    sim = pytest.importorskip("integer_ros.sim")
    out = tmp_path_factory.mktemp("ros") / "sim_vlp16"
    cfg = sim.load_sim_config(None, ["trajectory.source=procedural",
                                     f"trajectory.frames={FRAMES}", "sensor.preset=vlp16",
                                     "seed=0"])
    sim.simulate_sequence(cfg, out)
    return out


@pytest.fixture(scope="session")
def sim_bag(sim_sequence) -> Path:
    from integer_ros.io.bag import convert_kitti

    bag = sim_sequence.parent / "sim_vlp16_bag"
    convert_kitti(sim_sequence, bag)
    return bag


@pytest.fixture(scope="session")
def ground_truth(sim_bag):
    """(stamps_ns, T_world_velodyne) of the bag."""
    from integer_ros.io.bag import read_gt_poses

    return read_gt_poses(sim_bag)


@pytest.fixture(scope="session")
def ros_env() -> dict[str, str]:
    env = ros_environment()
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    return env


@pytest.fixture
def graph(ros_env):
    g = RosGraph(f"test_harness_{os.getpid()}", ros_env)
    yield g
    g.close()


@pytest.fixture
def start_node(tmp_path, ros_env):
    """Factory: ``start_node(params, *ros_args)`` -> a running register NodeProcess."""
    import yaml

    procs: list[NodeProcess] = []

    def start(params: dict | None = None, *ros_args: str) -> NodeProcess:
        params_file = None
        if params is not None:
            params_file = tmp_path / f"params_{len(procs)}.yaml"
            params_file.write_text(yaml.safe_dump({"register": {"ros__parameters": params}}))
        proc = NodeProcess(params_file, tmp_path / f"register_{len(procs)}.log", list(ros_args),
                           env=ros_env)
        procs.append(proc)
        return proc

    yield start
    for p in procs:
        p.stop()
