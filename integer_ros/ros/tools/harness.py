"""A register node in a child process, and this process's view of the ROS graph.

Used by the live evaluation and the ROS tests: :class:`NodeProcess` starts
``python -m integer_ros register`` and stops it with SIGINT (what Ctrl-C sends);
:class:`RosGraph` runs rclpy in this process on a background executor thread;
:class:`Recorder` records what the node publishes and gates a player in lock-step.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from integer_ros.errors import IntegerRosError

NODE_NAME = "register"
READY_TIMEOUT_S = 180.0  # torch + open3d imports and model construction on a busy CPU
ANSWER_TIMEOUT_S = 120.0  # one scan: an FPFH pair of 120k-point clouds takes seconds on CPU


# --------------------------------------------------------------------------- environment

def fastdds_profile() -> Path | None:
    """The shipped Fast DDS profile (source checkout, then the installed share dir)."""
    here = Path(__file__).resolve().parents[3] / "config" / "fastdds_shm.xml"
    if here.is_file():
        return here
    share = Path(sys.prefix) / "share" / "integer_ros" / "config" / "fastdds_shm.xml"
    return share if share.is_file() else None


def ros_environment(base: dict[str, str] | None = None) -> dict[str, str]:
    """``base`` (default os.environ) with the loopback-only ROS defaults filled in.

    Discovery stays on localhost, the shipped shared-memory profile is used, and a graph
    without ROS_DOMAIN_ID gets a private random domain (101..200).
    """
    env = dict(os.environ if base is None else base)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env.setdefault("ROS_DOMAIN_ID", str(random.SystemRandom().randint(101, 200)))
    profile = fastdds_profile()
    if profile is not None:
        env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(profile))
    return env


# --------------------------------------------------------------------------- node process

class NodeProcess:
    """A node as a child process (``python -m integer_ros register``, or ``verb="adapt"``)."""

    def __init__(self, params_file: Path | None, log_path: Path, ros_args: list[str] = (),
                 env: dict[str, str] | None = None, verb: str = "register"):
        cmd = [sys.executable, "-m", "integer_ros", verb, "--ros-args"]
        if params_file is not None:
            cmd += ["--params-file", str(params_file)]
        cmd += list(ros_args)
        self.cmd, self.log_path, self.verb = cmd, log_path, verb
        self._log = open(log_path, "wb")
        self.proc = subprocess.Popen(cmd, env=env or ros_environment(), stdout=self._log,
                                     stderr=subprocess.STDOUT)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_tail(self, lines: int = 15) -> str:
        self._log.flush()
        text = self.log_path.read_text(errors="replace").strip().splitlines()
        return "\n".join(text[-lines:])

    def stop(self, timeout: float = 30.0, sig: int = signal.SIGINT) -> int:
        """SIGINT (what Ctrl-C sends; or ``sig``), then SIGKILL after ``timeout``; the
        exit code."""
        if self.alive():
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode


# --------------------------------------------------------------------------- recorder

@dataclass
class Answer:
    """One output message of the node, as received."""

    stamp_ns: int
    msg: Any
    raw: bytes
    t_recv: float  # time.perf_counter()


@dataclass
class LiveRun:
    """What a live replay produced."""

    sent: list[int] = field(default_factory=list)  # scan stamps, in publish order
    t_sent: dict[int, float] = field(default_factory=dict)  # stamp -> perf_counter at publish
    t_probe: dict[int, float] = field(default_factory=dict)  # stamp -> a local copy arrived
    timing: dict[int, dict[str, float]] = field(default_factory=dict)  # ~/timing per scan
    relative: dict[int, Answer] = field(default_factory=dict)  # source stamp -> pose
    odometry: dict[int, Answer] = field(default_factory=dict)
    diagnostics: dict[str, str] = field(default_factory=dict)  # the last status' values
    timeouts: int = 0
    node_exit_code: int | None = None

    def answered(self) -> list[int]:
        """Stamps the node answered (a pose or an odometry message), in publish order."""
        return [s for s in self.sent if s in self.relative or s in self.odometry]

    def latencies_ms(self) -> np.ndarray:
        """Publish -> relative pose received, per scan (the first scan has none)."""
        return np.array([(a.t_recv - self.t_sent[s]) * 1e3 for s, a in self.relative.items()
                         if s in self.t_sent])

    def transfer_ms(self) -> np.ndarray:
        """Publish -> the probe subscriber in this process got the raw cloud, per scan."""
        return np.array([(t - self.t_sent[s]) * 1e3 for s, t in self.t_probe.items()
                         if s in self.t_sent])


class Recorder:
    """Subscribes to the node's outputs and gates the player (lock-step).

    With ``probe`` it also subscribes (raw CDR, no decode) to the played clouds: this
    process has its own DDS participant, so the arrival time of that copy measures what a
    cloud's trip through DDS costs, next to the node's own processing time.
    """

    def __init__(self, node, node_name: str = NODE_NAME, lockstep: bool = True,
                 points_topic: str = "/points", timeout_s: float = ANSWER_TIMEOUT_S,
                 probe: bool = True):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseWithCovarianceStamped
        from nav_msgs.msg import Odometry
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import PointCloud2

        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.run = LiveRun()
        self.node_name = node_name
        self.lockstep, self.points_topic, self.timeout_s = lockstep, points_topic, timeout_s
        self.relative_topic = f"/{node_name}/relative_pose"
        self.odometry_topic = f"/{node_name}/odometry"
        self._cond = threading.Condition()
        self.subs = [
            node.create_subscription(PoseWithCovarianceStamped, self.relative_topic,
                                     lambda m: self._on_answer(self.run.relative, m), qos),
            node.create_subscription(Odometry, self.odometry_topic,
                                     lambda m: self._on_answer(self.run.odometry, m), qos),
            node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 10),
            node.create_subscription(DiagnosticArray, f"/{node_name}/timing", self._on_timing,
                                     qos),
        ]
        self.diagnostics_count = 0
        if probe:
            self.subs.append(node.create_subscription(PointCloud2, points_topic, self._on_probe,
                                                      qos, raw=True))

    def _on_probe(self, raw: bytes) -> None:
        from integer_ros.ros.player import header_stamp_ns

        t = time.perf_counter()
        self.run.t_probe[header_stamp_ns(raw)] = t

    def _on_answer(self, store: dict, msg) -> None:
        from rclpy.serialization import serialize_message

        from integer_ros.ros.msgs import stamp_to_ns

        t = time.perf_counter()
        stamp = stamp_to_ns(msg.header.stamp)
        with self._cond:
            store[stamp] = Answer(stamp, msg, serialize_message(msg), t)
            self._cond.notify_all()

    def _on_timing(self, msg) -> None:
        from integer_ros.ros.msgs import stamp_to_ns

        values = {kv.key.removesuffix("_ms"): float(kv.value)
                  for status in msg.status for kv in status.values}
        with self._cond:
            self.run.timing[stamp_to_ns(msg.header.stamp)] = values

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            # "<full node name>: <what>", e.g. "/register: registration"
            if status.name.split(":")[0].lstrip("/") == self.node_name.lstrip("/"):
                with self._cond:
                    self.run.diagnostics = {kv.key: kv.value for kv in status.values}
                    self.diagnostics_count += 1
                    self._cond.notify_all()

    def outputs_matched(self) -> bool:
        return all(s.get_publisher_count() > 0 for s in self.subs[:2])

    def wait_answer(self, stamp: int, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self._cond:
            while stamp not in self.run.relative and stamp not in self.run.odometry:
                left = deadline - time.monotonic()
                if left <= 0:
                    self.run.timeouts += 1
                    return False
                self._cond.wait(left)
        return True

    def wait_diagnostics(self, newer_than: int, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self._cond:
            while self.diagnostics_count <= newer_than:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def before_publish(self, topic: str, _log_time: int, raw: bytes) -> None:
        """Player hook: wait for the answer to the previous scan, then note this one."""
        from integer_ros.ros.player import header_stamp_ns

        if topic != self.points_topic:
            return
        if self.lockstep and self.run.sent:
            self.wait_answer(self.run.sent[-1], self.timeout_s)
        stamp = header_stamp_ns(raw)
        self.run.sent.append(stamp)
        self.run.t_sent[stamp] = time.perf_counter()


# --------------------------------------------------------------------------- the replay

class RosGraph:
    """rclpy in this process: a node spun by a background executor thread."""

    def __init__(self, name: str, env: dict[str, str]):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "AMENT_PREFIX_PATH",
                    "FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_DOMAIN_ID"):
            if key in env:  # read by rmw at init: this process joins the child's graph
                os.environ[key] = env[key]
        self.context = Context()
        rclpy.init(args=[name], context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        from rclpy.executors import ExternalShutdownException

        try:
            self.executor.spin()
        except ExternalShutdownException:
            pass

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()
        self._thread.join(timeout=5.0)


def wait_until(cond, timeout: float, what: str, node_proc: NodeProcess | None = None) -> None:
    """Poll ``cond`` every 50 ms; IntegerRosError naming ``what`` on timeout or a dead node
    (with the node's last log lines when ``node_proc`` is given)."""
    deadline = time.monotonic() + timeout
    while not cond():
        if node_proc is not None and not node_proc.alive():
            raise IntegerRosError(f"the {node_proc.verb} node exited ({node_proc.proc.returncode}) "
                                  f"before {what}:\n{node_proc.log_tail()}")
        if time.monotonic() > deadline:
            tail = f":\n{node_proc.log_tail()}" if node_proc is not None else ""
            raise IntegerRosError(f"timed out after {timeout:.0f} s waiting for {what}{tail}")
        time.sleep(0.05)
