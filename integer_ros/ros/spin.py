"""The one Jazzy `main()` shape every node of this package uses."""

from __future__ import annotations

import sys
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node

from ..errors import IntegerRosError


def run_node(make_node: Callable[[], Node], name: str, args: list[str] | None = None,
             threads: int = 3) -> int:
    """init / spin / destroy_node / shutdown; Ctrl-C exits 0, a config error exits 2."""
    try:
        rclpy.init(args=args)
    except Exception as err:  # noqa: BLE001 - rcl argument errors: one line, no traceback
        print(f"{name}: error: bad ROS arguments: {err}", file=sys.stderr)
        return 2
    node = None
    executor = MultiThreadedExecutor(num_threads=threads)
    try:
        node = make_node()
        executor.add_node(node)
        executor.spin()
    except IntegerRosError as err:
        print(f"{name}: error: {err}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001 - see below
        # Ctrl-C shuts the context down from the signal handler; an executor that is just
        # building its wait set then raises RCLError ("context is not valid") instead of
        # ExternalShutdownException (seen once in 3000 scans of `soak --node adapt`).
        if rclpy.ok(context=executor.context):
            raise
    finally:
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
