"""``integer-ros play BAG`` / ``play``: publish a bag's topics over DDS with their timing.

The replacement for ``ros2 bag play`` where rosbag2 is not installed (its command line:
:mod:`integer_ros.cli.play`). Messages are read
raw (CDR bytes) with rosbags (rosbag2 folders) or the mcap library (bare ``.mcap``
files) and published as they are with ``Publisher.publish(bytes)``: exact bytes, no
decoding or encoding in Python. Timing follows the log time, divided by ``--rate``.
"""

from __future__ import annotations

import importlib
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

from integer_ros.errors import BagError

ACK_TIMEOUT_S = 5.0  # at the end of a play: wait this long for reliable readers' acks

QOS_CHOICES = ("recorded", "reliable", "sensor_data")
RELIABLE_DEPTH = 100
NS = 1_000_000_000


# --------------------------------------------------------------------------- bag access

@dataclass
class TopicMeta:
    msgtype: str
    count: int
    qos: list = field(default_factory=list)  # rosbags Qos tuples, as recorded (may be empty)


class RawBag:
    """Raw messages of a rosbag2 folder (rosbags) or a bare ``.mcap`` file (mcap)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag (expected a rosbag2 folder or a .mcap file)")
        self.topics: dict[str, TopicMeta] = {}
        self.start_ns = self.end_ns = 0
        try:
            if self.path.is_dir():
                self._scan_rosbag2()
            else:
                self._scan_mcap()
        except BagError:
            raise
        except Exception as err:  # corrupt files make the parsers raise almost anything
            raise BagError(f"{self.path}: cannot open bag ({type(err).__name__}: {err})") from err

    def _scan_rosbag2(self) -> None:
        from rosbags.rosbag2 import Reader

        if not (self.path / "metadata.yaml").is_file():
            raise BagError(f"{self.path}: not a rosbag2 folder (no metadata.yaml)")
        with Reader(self.path) as reader:
            for c in reader.connections:
                meta = self.topics.setdefault(c.topic, TopicMeta(c.msgtype, 0))
                meta.count += c.msgcount
                meta.qos += list(getattr(c.ext, "offered_qos_profiles", []) or [])
            self.start_ns, self.end_ns = reader.start_time, reader.end_time

    def _scan_mcap(self) -> None:
        from mcap.reader import make_reader
        from rosbags.rosbag2.metadata import parse_qos

        if self.path.suffix != ".mcap":
            raise BagError(f"{self.path}: not a bag; expected a rosbag2 folder or a .mcap file")
        with self.path.open("rb") as f:
            summary = make_reader(f).get_summary()
        if summary is None or summary.statistics is None:
            raise BagError(f"{self.path}: MCAP file has no summary; it was not closed properly")
        counts = summary.statistics.channel_message_counts
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            meta = self.topics.setdefault(ch.topic, TopicMeta(schema.name if schema else "", 0))
            meta.count += counts.get(cid, 0)
            meta.qos += parse_qos(ch.metadata.get("offered_qos_profiles", ""))
        self.start_ns = summary.statistics.message_start_time
        self.end_ns = summary.statistics.message_end_time

    def messages(self, topics: list[str], start_ns: int, stop_ns: int
                 ) -> Iterator[tuple[int, str, bytes]]:
        """``(log_time_ns, topic, raw CDR)`` in log-time order, ``start <= t < stop``."""
        try:
            if self.path.is_dir():
                from rosbags.rosbag2 import Reader

                with Reader(self.path) as reader:
                    conns = [c for c in reader.connections if c.topic in topics]
                    for conn, t, raw in reader.messages(connections=conns, start=start_ns,
                                                        stop=stop_ns):
                        yield t, conn.topic, bytes(raw)
            else:
                from mcap.reader import make_reader

                with self.path.open("rb") as f:
                    for _s, ch, msg in make_reader(f).iter_messages(
                            topics=topics, start_time=start_ns, end_time=stop_ns,
                            log_time_order=True):
                        yield msg.log_time, ch.topic, bytes(msg.data)
        except Exception as err:  # noqa: BLE001 - name the file, whatever the parser raised
            raise BagError(f"{self.path}: corrupt or truncated while reading "
                           f"({type(err).__name__}: {err})") from err


def header_stamp_ns(raw: bytes) -> int:
    """``header.stamp`` of a CDR message whose first field is a std_msgs/Header."""
    little = raw[1] == 1  # encapsulation: 0x0001 CDR_LE, 0x0000 CDR_BE
    sec, nsec = struct.unpack_from("<iI" if little else ">iI", raw, 4)
    return sec * NS + nsec


def message_class(msgtype: str) -> Any:
    """``sensor_msgs/msg/PointCloud2`` -> the rclpy message class."""
    try:
        pkg, kind, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ValueError, ImportError, AttributeError) as err:
        raise BagError(f"message type {msgtype} is not available to rclpy ({err})") from err


def qos_profile(choice: str, recorded: list) -> Any:
    """The publisher QoS: reliable (depth 100), sensor_data, or the recorded offer."""
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        QoSProfile,
        ReliabilityPolicy,
        qos_profile_sensor_data,
    )

    reliable = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=RELIABLE_DEPTH,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    if choice == "sensor_data":
        return qos_profile_sensor_data
    if choice == "reliable" or not recorded:
        return reliable
    # several recorded publishers: offer what all of them offered (as rosbag2 does)
    best_effort = any(q.reliability.name == "BEST_EFFORT" for q in recorded)
    transient = all(q.durability.name == "TRANSIENT_LOCAL" for q in recorded)
    depth = max((q.depth for q in recorded), default=0)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth if depth > 0 else 10,
        reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient else DurabilityPolicy.VOLATILE)


# --------------------------------------------------------------------------- player

@dataclass(frozen=True)
class PlayOptions:
    rate: float = 1.0
    clock_hz: float = 0.0  # 0: no /clock
    loop: bool = False
    topics: list[str] | None = None  # None: every topic
    start: float = 0.0  # s from the bag start
    duration: float | None = None  # s
    qos: str = "recorded"
    wait_for_subscribers: int = 0
    wait_topic: str | None = None  # None: the first PointCloud2 topic
    wait_timeout: float = 30.0
    progress: bool = True

    def check(self) -> None:
        if self.rate <= 0:
            raise BagError(f"--rate must be > 0, got {self.rate}")
        if self.clock_hz < 0 or self.start < 0 or (self.duration is not None
                                                   and self.duration <= 0):
            raise BagError("--clock must be >= 0, --start >= 0 and --duration > 0")
        if self.qos not in QOS_CHOICES:
            raise BagError(f"--qos {self.qos}: use one of {', '.join(QOS_CHOICES)}")


Hook = Callable[[str, int, bytes], None]


class Player:
    """Publishes a bag through ``node``'s publishers; :meth:`play` blocks until done.

    Args:
        node: an rclpy node that owns the publishers.
        bag: the bag path.
        options: what to play and how.
        before_publish: called with ``(topic, log_time_ns, raw)`` right before each
            message is published; may block (live evaluation uses it for lock-step).
    """

    def __init__(self, node, bag: str | Path, options: PlayOptions,
                 before_publish: Hook | None = None):
        from rosgraph_msgs.msg import Clock

        options.check()
        self.node, self.opts, self.before_publish = node, options, before_publish
        self.bag = RawBag(bag)
        wanted = options.topics or sorted(self.bag.topics)
        missing = [t for t in wanted if t not in self.bag.topics]
        if missing:
            have = ", ".join(f"{t} [{m.msgtype}]" for t, m in sorted(self.bag.topics.items()))
            raise BagError(f"{bag}: no topic(s) {', '.join(missing)}; it has: {have}")
        self.topics = wanted
        self.publishers = {
            t: node.create_publisher(message_class(self.bag.topics[t].msgtype), t,
                                     qos_profile(options.qos, self.bag.topics[t].qos))
            for t in wanted}
        self.clock_pub = node.create_publisher(Clock, "/clock", 10) if options.clock_hz else None
        self._clock_msg = Clock
        self.published = 0

    @property
    def wait_topic(self) -> str | None:
        if self.opts.wait_topic:
            return self.opts.wait_topic
        clouds = [t for t in self.topics
                  if self.bag.topics[t].msgtype == "sensor_msgs/msg/PointCloud2"]
        return clouds[0] if clouds else (self.topics[0] if self.topics else None)

    def wait_for_subscribers(self) -> None:
        n, topic = self.opts.wait_for_subscribers, self.wait_topic
        if n <= 0 or topic is None:
            return
        pub = self.publishers.get(topic)
        if pub is None:
            raise BagError(f"--wait-topic {topic} is not played")
        deadline = time.monotonic() + self.opts.wait_timeout
        while pub.get_subscription_count() < n:
            if time.monotonic() > deadline:
                raise BagError(f"{pub.get_subscription_count()} of {n} subscriber(s) on "
                               f"{pub.topic_name} after {self.opts.wait_timeout:.0f} s; is the "
                               "node running on the same ROS_DOMAIN_ID with a matching QoS?")
            time.sleep(0.05)
        time.sleep(0.5)  # the writer sees the reader first; let the reader see the writer

    def window(self) -> tuple[int, int]:
        start = self.bag.start_ns + round(self.opts.start * NS)
        stop = self.bag.end_ns + 1
        if self.opts.duration is not None:
            stop = min(stop, start + round(self.opts.duration * NS))
        return start, stop

    def play(self) -> int:
        """Play (loops forever with ``loop``); returns the number of messages published."""
        self.wait_for_subscribers()
        start, stop = self.window()
        while True:
            self._play_once(start, stop)
            if not self.opts.loop:
                self.wait_for_acks(ACK_TIMEOUT_S)
                return self.published

    def wait_for_acks(self, timeout_s: float) -> None:
        """Reliable messages still in flight reach their readers before the process exits
        (``ros2 bag play`` has ``--wait-for-all-acked`` for the same reason); best-effort
        publishers return at once."""
        from rclpy.duration import Duration

        for pub in self.publishers.values():
            pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_s * 1e9)))

    def _play_once(self, start: int, stop: int) -> None:
        from tqdm import tqdm

        total_s = max((stop - start) / NS, 0.0)
        bar = tqdm(total=round(total_s, 1), unit="s", disable=not self.opts.progress,
                   desc=f"play x{self.opts.rate:g}", bar_format="{desc}: {percentage:3.0f}%|"
                   "{bar}| {n:.1f}/{total:.1f} s bag [{elapsed}<{remaining}]{postfix}")
        wall0 = time.monotonic()
        t_first = None
        try:
            for t, topic, raw in self.bag.messages(self.topics, start, stop):
                if t_first is None:
                    t_first = t
                self._sleep_until(wall0 + (t - t_first) / NS / self.opts.rate, t_first, wall0)
                if self.clock_pub is not None:
                    self._publish_clock(t)
                if self.before_publish is not None:
                    self.before_publish(topic, t, raw)
                self.publishers[topic].publish(raw)
                self.published += 1
                bar.set_postfix_str(f"{self.published} msgs", refresh=False)
                bar.update(round(min((t - start) / NS, total_s), 1) - bar.n)  # rate-limited
        finally:
            bar.close()

    def _sleep_until(self, wall_target: float, t_first: int, wall0: float) -> None:
        period = 1.0 / self.opts.clock_hz if self.clock_pub is not None else None
        while True:
            left = wall_target - time.monotonic()
            if left <= 0:
                return
            if period is None:
                time.sleep(left)
                return
            time.sleep(min(left, period))
            bag_now = t_first + round((time.monotonic() - wall0) * self.opts.rate * NS)
            self._publish_clock(bag_now)

    def _publish_clock(self, t_ns: int) -> None:
        from builtin_interfaces.msg import Time

        msg = self._clock_msg()
        msg.clock = Time(sec=t_ns // NS, nanosec=t_ns % NS)
        self.clock_pub.publish(msg)


# --------------------------------------------------------------------------- one play

def play_bag(bag: str | Path, options: PlayOptions, ros_args: list[str] | tuple[str, ...] = ()
             ) -> int:
    """Play ``bag`` from a node of its own (rclpy started with ``--ros-args ROS_ARGS``).

    Errors are IntegerRosError, raised before rclpy starts where they can be (bad options,
    a missing or corrupt bag). Ctrl-C ends the play quietly.

    Returns:
        The number of messages published.
    """
    options.check()
    RawBag(bag)  # a missing or corrupt bag fails before rclpy starts
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=["play", "--ros-args", *ros_args] if ros_args else ["play"])
    node = rclpy.create_node("integer_ros_player")
    player = None
    try:
        player = Player(node, bag, options)
        player.play()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:  # noqa: BLE001 - Ctrl-C that lands inside publish(): see ros/spin.py
        if rclpy.ok(context=node.context):
            raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return player.published if player is not None else 0
