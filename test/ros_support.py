"""Whether the ROS 2 stack must be present: skip locally, fail in CI.

``INTEGER_ROS_REQUIRE_ROS=1`` (set by ``make test`` and ``.ci/run``) turns a missing or
broken rclpy, rmw or message package into a session failure (test/conftest.py checks it
before collection); without it the ROS tests skip where the stack is absent.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
from types import ModuleType

import pytest

REQUIRE_ENV = "INTEGER_ROS_REQUIRE_ROS"
ROS_MODULES = ("rclpy", "rmw_fastrtps_cpp", "sensor_msgs.msg", "geometry_msgs.msg",
               "nav_msgs.msg", "diagnostic_msgs.msg", "std_srvs.srv")
# A context, a node and a publisher: this loads the rmw's shared library, not only rclpy.
_PROBE = """
import rclpy
from rclpy.context import Context
from std_msgs.msg import String
ctx = Context()
rclpy.init(context=ctx)
node = rclpy.create_node("integer_ros_ros_probe", context=ctx)
node.create_publisher(String, "integer_ros_ros_probe", 1)
print(rclpy.get_rmw_implementation_identifier())
node.destroy_node()
rclpy.shutdown(context=ctx)
"""


def ros_required() -> bool:
    return os.environ.get(REQUIRE_ENV, "") not in ("", "0")


def ros_problems(timeout: float = 120.0) -> list[str]:
    """Empty when every ROS module imports and a node starts on rmw_fastrtps_cpp."""
    problems = []
    for name in ROS_MODULES:
        try:
            importlib.import_module(name)
        except Exception as err:  # noqa: BLE001 (a broken wheel raises anything)
            problems.append(f"import {name}: {type(err).__name__}: {err}")
    if problems:
        return problems
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                              timeout=timeout, env=dict(os.environ))
    except subprocess.TimeoutExpired:
        return [f"starting an rclpy node took over {timeout:.0f} s"]
    if done.returncode != 0:
        return [f"starting an rclpy node failed: {done.stderr.strip()[-1500:]}"]
    rmw = done.stdout.strip().splitlines()[-1:] or [""]
    if rmw[0] != "rmw_fastrtps_cpp":
        return [f"the node runs on rmw {rmw[0]!r}, not rmw_fastrtps_cpp"]
    return []


def stop(problems: list[str]) -> None:
    """End the whole run with exit status 3 and say why."""
    pytest.exit(f"{REQUIRE_ENV}=1 but the ROS 2 stack is not usable:\n  "
                + "\n  ".join(problems), returncode=3)


def import_ros(name: str = "rclpy") -> ModuleType:
    """The module; a skip when it is absent, unless the ROS stack is required."""
    if not ros_required():
        return pytest.importorskip(name, reason=f"{name} not importable ({REQUIRE_ENV} unset)")
    try:
        return importlib.import_module(name)
    except Exception as err:  # noqa: BLE001 (a broken wheel raises anything)
        stop([f"import {name}: {type(err).__name__}: {err}"])
        raise  # not reached: stop() raises
