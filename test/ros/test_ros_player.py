"""The bag player: timing, windows, topics, loop, QoS, /clock and its errors."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ros_helpers import FRAMES, reliable, wait_until

pytestmark = pytest.mark.ros
NS = 1_000_000_000


def _play(ros_env, *args, **kw):
    return subprocess.run([sys.executable, "-m", "integer_ros", "play", *args, "--quiet"],
                          env=ros_env, capture_output=True, text=True, timeout=60, **kw)


def _listen(graph, topic, msg_type, qos=None):
    got = []
    graph.node.create_subscription(msg_type, topic, lambda m: got.append((time.monotonic(), m)),
                                   qos or reliable(200))
    return got


def test_window_rate_topics_and_clock_from_a_bare_mcap_file(sim_bag, graph, ros_env):
    from geometry_msgs.msg import PoseStamped
    from rosgraph_msgs.msg import Clock

    from integer_ros.ros.msgs import stamp_to_ns

    poses = _listen(graph, "/gt/pose", PoseStamped)
    clouds = _listen(graph, "/points", __import__("sensor_msgs.msg").msg.PointCloud2)
    clock = _listen(graph, "/clock", Clock, reliable(1000))
    mcap = next(Path(sim_bag).glob("*.mcap"))
    t0 = time.monotonic()
    proc = _play(ros_env, str(mcap), "--topics", "/gt/pose", "--start", "0.5", "--duration",
                 "1.0", "--rate", "4", "--clock", "50", "--wait-for-subscribers", "1")
    wall = time.monotonic() - t0
    assert proc.returncode == 0, proc.stderr
    wait_until(lambda: len(poses) >= 10, 30, "the poses of the window")
    stamps = [stamp_to_ns(m.header.stamp) for _, m in poses]
    first = 1_600_000_000 * NS  # convert_kitti's epoch; times.txt starts at 0
    assert all(first + NS // 2 <= s < first + 3 * NS // 2 for s in stamps), stamps
    assert len(stamps) == 10 and not clouds  # only the chosen topic
    span = poses[-1][0] - poses[0][0]
    assert 0.15 < span < 0.6 and wall > 0.2  # 0.9 s of bag at x4 = 0.225 s (x1: 0.9 s)
    assert clock and all(stamp_to_ns(m.clock) >= first + NS // 2 for _, m in clock)


def _best_effort_copy(bag: Path, out: Path) -> Path:
    """``bag``'s /gt/pose rewritten as if recorded from a best-effort, depth-5 publisher
    (the QoS in metadata.yaml and in the MCAP channel, as rosbag2 records it)."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer

    forever = QosTime(9223372036, 854775807)
    qos = Qos(QosHistory.KEEP_LAST, 5, QosReliability.BEST_EFFORT, QosDurability.VOLATILE,
              forever, forever, QosLiveliness.AUTOMATIC, forever, False)
    with Reader(bag) as reader, Writer(out, version=9,
                                       storage_plugin=StoragePlugin.MCAP) as writer:
        (conn,) = [c for c in reader.connections if c.topic == "/gt/pose"]
        new = writer.add_connection("/gt/pose", conn.msgtype, msgdef=conn.msgdef.data,
                                    rihs01=conn.digest, offered_qos_profiles=[qos])
        for _, t, raw in reader.messages(connections=[conn]):
            writer.write(new, t, raw)
    return out


def _offered(graph, topic: str) -> list:
    return [i.qos_profile for i in graph.node.get_publishers_info_by_topic(topic)]


def test_loop_replays_until_ctrl_c_and_recorded_qos(sim_bag, graph, ros_env, tmp_path):
    """--qos recorded offers the bag's recorded best-effort QoS, not the reliable default:
    the publisher on the graph says so, and a reliable subscriber never matches it."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import ReliabilityPolicy, qos_profile_sensor_data

    bag = _best_effort_copy(Path(sim_bag), tmp_path / "best_effort_bag")
    poses = _listen(graph, "/gt/pose", PoseStamped, qos_profile_sensor_data)
    strict = _listen(graph, "/gt/pose", PoseStamped, reliable(200))
    cmd = [sys.executable, "-m", "integer_ros.cli.play"]  # `ros2 run integer_ros play` runs it
    proc = subprocess.Popen(cmd + [str(bag), "--topics", "/gt/pose", "--loop", "--rate",
                                   "10", "--qos", "recorded", "--quiet"], env=ros_env,
                            stderr=subprocess.PIPE, text=True)
    try:
        wait_until(lambda: len(poses) > FRAMES + 5, 30, "a second pass of the bag")
        offered = _offered(graph, "/gt/pose")
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert [q.reliability for q in offered] == [ReliabilityPolicy.BEST_EFFORT]
    assert strict == []  # reliable readers do not match a best-effort writer


def test_qos_reliable_overrides_the_recorded_offer(sim_bag, graph, ros_env, tmp_path):
    from geometry_msgs.msg import PoseStamped
    from rclpy.qos import ReliabilityPolicy

    bag = _best_effort_copy(Path(sim_bag), tmp_path / "best_effort_bag")
    poses = _listen(graph, "/gt/pose", PoseStamped, reliable(200))
    cmd = [sys.executable, "-m", "integer_ros.cli.play"]
    proc = subprocess.Popen(cmd + [str(bag), "--topics", "/gt/pose", "--loop", "--rate",
                                   "10", "--qos", "reliable", "--quiet"], env=ros_env,
                            stderr=subprocess.PIPE, text=True)
    try:
        wait_until(lambda: len(poses) > 5, 30, "poses on a reliable subscriber")
        offered = _offered(graph, "/gt/pose")
    finally:
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    assert [q.reliability for q in offered] == [ReliabilityPolicy.RELIABLE]


@pytest.mark.parametrize("args, message", [
    (["/nonexistent/bag"], "no such bag"),
    (["BAG", "--topics", "/nope"], "no topic"),
    (["BAG", "--rate", "0"], "--rate must be > 0"),
    (["BAG", "--wait-for-subscribers", "1", "--wait-timeout", "0.5", "--topics", "/gt/pose"],
     "0 of 1 subscriber"),
])
def test_player_errors_are_one_line_exit_2(sim_bag, ros_env, args, message):
    args = [str(sim_bag) if a == "BAG" else a for a in args]
    proc = _play(ros_env, *args)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and "Traceback" not in proc.stderr


def test_header_stamp_of_raw_cdr():
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import PointCloud2

    from integer_ros.ros.player import header_stamp_ns

    msg = PointCloud2()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1_600_000_123, 456_789
    assert header_stamp_ns(serialize_message(msg)) == 1_600_000_123 * NS + 456_789
