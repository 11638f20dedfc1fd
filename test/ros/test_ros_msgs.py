"""Message conversions and parameters, with real rclpy objects (no DDS traffic)."""

import numpy as np
import pytest
from ros_support import import_ros  # noqa: E402

rclpy = import_ros("rclpy")  # a skip only where INTEGER_ROS_REQUIRE_ROS is unset

from integer_ros import config as C  # noqa: E402
from integer_ros.errors import ConfigError  # noqa: E402
from integer_ros.geometry import make_transform, rotation_about_axis  # noqa: E402
from integer_ros.io.cloud import Cloud  # noqa: E402
from integer_ros.ros import msgs  # noqa: E402
from integer_ros.ros.params import declare_config, param_specs  # noqa: E402

ROOT = __import__("pathlib").Path(__file__).resolve().parents[2]


def test_cloud_round_trip_through_an_rclpy_pointcloud2():
    rng = np.random.default_rng(1)
    cloud = Cloud(rng.normal(size=(1000, 3)).astype(np.float32),
                  intensity=rng.uniform(0, 1, 1000), ring=rng.integers(0, 64, 1000),
                  time=rng.uniform(0, 0.1, 1000), frame_id="velodyne",
                  stamp_ns=1_600_000_000_123_456_789)
    msg = msgs.cloud_to_msg(cloud)
    assert type(msg).__module__.startswith("sensor_msgs")
    assert msg.header.stamp.sec == 1_600_000_000 and msg.header.stamp.nanosec == 123_456_789
    back = msgs.cloud_from_msg(msg)
    assert back.frame_id == "velodyne" and back.stamp_ns == cloud.stamp_ns
    assert np.array_equal(back.points, cloud.points)
    assert np.allclose(back.intensity, cloud.intensity)
    assert np.array_equal(back.ring, cloud.ring)
    assert np.allclose(back.time, cloud.time)


def test_poses_stamps_and_frames():
    T = make_transform(rotation_about_axis([0.3, 0.1, 1.0], 0.7), [1.0, -2.0, 0.5])
    assert np.allclose(msgs.matrix_from_pose(msgs.pose_from_matrix(T)), T)
    assert msgs.stamp_to_ns(msgs.ns_to_stamp(12_345_678_901)) == 12_345_678_901
    cov = np.diag(np.arange(1.0, 7.0))
    rel = msgs.relative_pose_msg(T, cov, 5_000_000_001, "velodyne")
    assert rel.header.frame_id == "velodyne" and msgs.stamp_to_ns(rel.header.stamp) == 5_000_000_001
    assert np.allclose(msgs.covariance_from_msg(rel), cov)
    odo = msgs.odometry_msg(T, cov, 7, "odom", "velodyne", np.ones(3), np.zeros(3))
    assert odo.header.frame_id == "odom" and odo.child_frame_id == "velodyne"
    assert odo.twist.twist.linear.x == 1.0
    ps = msgs.pose_stamped_msg(T, 9, "odom")
    assert np.allclose(msgs.matrix_from_pose(ps.pose), T)


# --------------------------------------------------------------------------- parameters

def test_every_config_field_is_a_parameter_with_type_and_description():
    specs = {s.name: s for s in param_specs()}
    assert set(specs) == set(C.flatten(C.to_dict(C.RegisterNodeConfig())))
    assert specs["sc2pcr.inlier_threshold"].ros_type.name == "DOUBLE"
    assert specs["registration.yaw_priors_deg"].ros_type.name == "DOUBLE_ARRAY"
    assert "model.channels" not in specs  # the widths come from the checkpoint
    assert specs["node.watch_weights"].ros_type.name == "BOOL"
    assert "OLDEST" in specs["node.queue_size"].description
    assert all(s.description for s in specs.values())


@pytest.fixture
def ros_node():
    made = []

    def make(*ros_args):
        ctx = rclpy.context.Context()
        rclpy.init(args=["test", "--ros-args", *ros_args], context=ctx)
        node = rclpy.create_node("register", context=ctx)
        made.append((node, ctx))
        return node

    yield make
    for node, ctx in made:
        node.destroy_node()
        ctx.try_shutdown()


def test_params_file_gives_the_same_config_as_the_cli(ros_node, tmp_path):
    node = ros_node("--params-file", str(ROOT / "config" / "register.yaml"),
                    "-p", "node.keyframe_distance:=2", "-p", "sc2pcr.k1:=40")
    cfg = declare_config(node)
    expected = C.load_config(C.RegisterNodeConfig, ROOT / "config" / "register.yaml",
                             ["node.keyframe_distance=2", "sc2pcr.k1=40"], node_name="register")
    assert cfg == expected
    assert node.get_parameter("node.keyframe_distance").value == 2.0  # int accepted for float
    assert node.get_parameter("model.checkpoint").value == "coarse50"  # the node's network
    d = node.describe_parameter("registration.method")
    assert d.read_only and "fpfh" in d.additional_constraints and d.description
    ok = node.set_parameters([rclpy.parameter.Parameter("sc2pcr.k1", value=3)])[0]
    assert not ok.successful and "read-only" in ok.reason
    ok = node.set_parameters([rclpy.parameter.Parameter("model.checkpoint", value="x.pt")])[0]
    assert ok.successful  # read again by ~/reload_weights


@pytest.mark.parametrize("arg, message", [
    ("sc2pcr.kk:=3", "unknown config key.*'sc2pcr': kk"),
    ("node.qos:=fast", "node.qos 'fast'"),
    ("sc2pcr.k1:=2.5", "sc2pcr.k1: expected an integer"),
    ("data.voxel_size:=-1.0", "data.voxel_size must be > 0"),
])
def test_bad_parameters_raise_the_cli_config_error(ros_node, arg, message):
    node = ros_node("-p", arg)
    with pytest.raises(ConfigError, match=message):
        declare_config(node)
    assert not node.has_parameter("data.voxel_size")  # nothing declared from a bad config


def test_docs_table_lists_every_parameter():
    doc = (ROOT / "docs" / "ROS_INTERFACE.md").read_text()
    missing = [s.name for s in param_specs() if f"| `{s.name}` |" not in doc]
    assert not missing, f"docs/ROS_INTERFACE.md lacks parameters: {missing}"


def test_player_qos_follows_the_recorded_offer():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    from integer_ros.ros.player import qos_profile

    def offer(rel, dur, depth=7):
        t = QosTime(0, 0)
        return Qos(QosHistory.KEEP_LAST, depth, rel, dur, t, t, QosLiveliness.AUTOMATIC, t,
                   False)

    reliable = offer(QosReliability.RELIABLE, QosDurability.VOLATILE)
    best = offer(QosReliability.BEST_EFFORT, QosDurability.VOLATILE, depth=5)
    latched = offer(QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, depth=1)
    q = qos_profile("recorded", [reliable])
    assert q.reliability == ReliabilityPolicy.RELIABLE and q.depth == 7
    q = qos_profile("recorded", [reliable, best])  # what every recorded publisher offered
    assert q.reliability == ReliabilityPolicy.BEST_EFFORT
    assert qos_profile("recorded", [latched]).durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert qos_profile("recorded", []).reliability == ReliabilityPolicy.RELIABLE
    assert qos_profile("sensor_data", [reliable]).reliability == ReliabilityPolicy.BEST_EFFORT
    assert qos_profile("reliable", [best]).depth == 100
