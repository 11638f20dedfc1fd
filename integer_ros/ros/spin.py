"""The one Jazzy `main()` shape every node of this package uses.

A node whose heavy work is a loop (registration, training) runs that loop in the
process's main thread and spins the executor beside it: measured on this 2-core CPU,
torch's two-thread kernels ran 3.3x slower from a Python worker thread than from the main
thread (describe of a KITTI scan 714 vs 214 ms; with one thread both ~255 ms; calling
torch.set_num_threads inside the worker does not help).  ``integer-ros bench
--sections threads`` repeats the measurement.
"""

from __future__ import annotations

import faulthandler
import signal
import sys
import threading
from contextlib import contextmanager
from typing import Callable

import rclpy
from rclpy.executors import (
    Executor,
    ExternalShutdownException,
    MultiThreadedExecutor,
    SingleThreadedExecutor,
)
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from integer_ros.errors import IntegerRosError
from integer_ros.ros.heap import freeze_survivors

# A node still running this long after its stop signal prints every thread's stack to
# stderr (faulthandler: also when a thread holds the GIL), so a stop that hangs says where.
EXIT_WATCHDOG_S = 20.0


class LoopNode:
    """Mixin of a node whose heavy work is ``self._work()``, a loop that returns once
    ``self._stop`` is set: the loop runs in its own thread (composition, tests) or, with
    ``worker_thread=False``, in the caller's (:func:`run_node` with ``main_loop``)."""

    _stop: threading.Event
    _worker: threading.Thread | None = None

    def _work(self) -> None:  # pragma: no cover - every node defines it
        raise NotImplementedError

    def _start_worker(self, worker_thread: bool, name: str) -> None:
        self._worker = None
        if worker_thread:
            self._worker = threading.Thread(target=self._work, name=name, daemon=True)
            self._worker.start()

    def run_worker(self) -> None:
        """The loop in the calling thread, until :meth:`stop_worker`."""
        self._work()

    def stop_worker(self) -> None:
        """Ask the loop to return after the item (scan, step) in progress."""
        self._stop.set()

    def _join_worker(self, timeout: float) -> bool:
        """Stop the loop and wait for its thread; True once no loop runs any more."""
        self._stop.set()
        if self._worker is not None and self._worker.is_alive():
            self._worker.join(timeout=timeout)
        return self._worker is None or not self._worker.is_alive()


def run_node(make_node: Callable[..., Node], name: str, args: list[str] | None = None,
             threads: int = 3, main_loop: bool = False) -> int:
    """init / spin / destroy_node / shutdown; Ctrl-C exits 0, a config error exits 2.

    The executor has ``threads`` threads, or the node's own ``executor_threads`` where it
    has one (read from its parameters, so the executor is built after the node): 1 is
    rclpy's SingleThreadedExecutor, more a MultiThreadedExecutor of that many.

    ``main_loop``: ``make_node(worker_thread=False)`` builds a :class:`LoopNode`; its loop
    runs in this (the main) thread and the executor spins in a background thread.  SIGINT and SIGTERM
    then ask the loop to stop after its current item (a second signal interrupts), so a
    scan or training step is never cut in half.
    """
    try:
        rclpy.init(args=args, signal_handler_options=(
            SignalHandlerOptions.NO if main_loop else None))
    except Exception as err:  # noqa: BLE001 - rcl argument errors: one line, no traceback
        print(f"{name}: error: bad ROS arguments: {err}", file=sys.stderr)
        return 2
    node = None
    executor: Executor | None = None
    stop_asked = threading.Event()

    def stop() -> None:
        stop_asked.set()
        if node is not None:
            node.stop_worker()

    try:
        with _stop_on_signals(stop, enabled=main_loop):
            node = make_node(worker_thread=False) if main_loop else make_node()
            freeze_survivors()  # no full collection rescans the start-up's objects: heap.py
            threads = getattr(node, "executor_threads", threads)
            executor = make_executor(threads)
            node.get_logger().info(f"callbacks run on a {type(executor).__name__}"
                                   f"{f' of {threads} threads' if threads > 1 else ''}")
            executor.add_node(node)
            if stop_asked.is_set():  # a signal while the node was being built
                node.stop_worker()
            if main_loop:
                _spin_beside(executor, node)
            else:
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
        if executor is None or rclpy.ok(context=executor.context):
            raise
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def make_executor(threads: int) -> Executor:
    """rclpy's SingleThreadedExecutor for 1 thread, a MultiThreadedExecutor for more."""
    if threads <= 1:
        return SingleThreadedExecutor()
    return MultiThreadedExecutor(num_threads=threads)


def _spin_beside(executor: Executor, node: LoopNode) -> None:
    """The node's loop here, the executor in a daemon thread; an executor failure stops
    the loop and is raised here."""
    failure: list[BaseException] = []

    def spin() -> None:
        try:
            executor.spin()
        except ExternalShutdownException:
            pass
        except BaseException as err:  # noqa: BLE001 - handed to the main thread
            failure.append(err)
        finally:
            node.stop_worker()

    thread = threading.Thread(target=spin, name="ros-executor", daemon=True)
    thread.start()
    node.run_worker()
    executor.shutdown()
    thread.join(timeout=5.0)
    if failure:
        raise failure[0]


@contextmanager
def _stop_on_signals(stop: Callable[[], None], enabled: bool):
    """SIGINT / SIGTERM call ``stop`` once; a second one raises KeyboardInterrupt.  The
    first also arms the exit watchdog (``EXIT_WATCHDOG_S``)."""
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield
        return
    seen = []

    def handler(signum, _frame):
        if seen:
            raise KeyboardInterrupt
        seen.append(signum)
        faulthandler.dump_traceback_later(EXIT_WATCHDOG_S, exit=False)
        stop()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
