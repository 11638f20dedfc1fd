"""Frames of the register node: base extrinsic, TF content, the publish_tf switch."""

from __future__ import annotations

import numpy as np
import pytest

from integer_ros.geometry import invert, make_transform, rotation_about_axis
from integer_ros.registration.odometry import twist_from_motion
from integer_ros.ros.frames import BaseFrame, StaticTree, transform_from_xyz_rpy


def test_xyz_rpy_follows_ros_fixed_axes():
    T = transform_from_xyz_rpy([1, 2, 3, 0, 0, np.pi / 2])
    assert np.allclose(T[:3, 3], [1, 2, 3])
    assert np.allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0])  # yaw 90 deg: x -> y
    T = transform_from_xyz_rpy([0, 0, 0, 0.1, 0.2, 0.3])
    R = (rotation_about_axis([0, 0, 1], 0.3) @ rotation_about_axis([0, 1, 0], 0.2)
         @ rotation_about_axis([1, 0, 0], 0.1))
    assert np.allclose(T[:3, :3], R)


def test_base_odometry_and_twist_match_the_base_motion():
    """A sensor 1.5 m ahead of and 1.8 m above the base, yawed: the base's own motion."""
    B = transform_from_xyz_rpy([1.5, 0.0, 1.8, 0.0, 0.05, 0.3])
    frames = BaseFrame(B)
    # the vehicle (base) drives 1 m forward while turning 0.1 rad in 0.1 s
    M_base = make_transform(rotation_about_axis([0, 0, 1], 0.1), [1.0, 0.05, 0.0])
    M_sensor = invert(B) @ M_base @ B
    assert np.allclose(frames.pose(M_sensor), M_base)
    v_s, w_s = twist_from_motion(M_sensor, 0.1)
    v_b, w_b = frames.twist(v_s, w_s, 0.1)
    v_ref, w_ref = twist_from_motion(M_base, 0.1)
    assert np.allclose(w_b, w_ref)
    assert np.allclose(v_b, v_ref)
    v0, w0 = frames.twist(v_s, w_s, 0.0)  # instantaneous: first order in the turn
    assert np.allclose(w0, w_ref) and np.allclose(v0, v_ref, atol=0.1)
    assert frames.covariance(np.eye(6)).shape == (6, 6)
    assert BaseFrame(np.eye(4)).identity and not frames.identity


def test_static_tree_composes_chains_and_says_when_it_cannot():
    """base_link -> mount -> lidar (and base_link -> imu): every lookup is the product of
    the links, either way round and across branches; a missing link gives None."""
    B_mount = transform_from_xyz_rpy([1.0, 0.0, 1.5, 0.0, 0.1, 0.0])
    M_lidar = transform_from_xyz_rpy([0.2, 0.0, 0.3, 0.0, 0.0, np.pi / 2])
    B_imu = transform_from_xyz_rpy([-0.5, 0.1, 0.2, 0.0, 0.0, 0.3])
    tree = StaticTree()
    assert tree.lookup("base_link", "lidar") is None
    tree.add("base_link", "mount", B_mount)
    assert tree.lookup("base_link", "lidar") is None  # mount -> lidar not heard yet
    tree.add("/mount", "lidar", M_lidar)  # a leading slash names the same frame
    tree.add("base_link", "imu", B_imu)
    assert np.allclose(tree.lookup("base_link", "lidar"), B_mount @ M_lidar)
    assert np.allclose(tree.lookup("lidar", "base_link"), invert(B_mount @ M_lidar))
    assert np.allclose(tree.lookup("imu", "lidar"), invert(B_imu) @ B_mount @ M_lidar)
    assert np.allclose(tree.lookup("lidar", "lidar"), np.eye(4))
    assert tree.lookup("base_link", "camera") is None
    tree.add("mount", "lidar", np.eye(4))  # re-published: the newest wins
    assert np.allclose(tree.lookup("base_link", "lidar"), B_mount)
    tree.add("lidar", "base_link", np.eye(4))  # a loop: never an endless walk
    assert tree.lookup("base_link", "camera") is None


def test_transforms_of_a_tf_message():
    """TFMessage.transforms -> (parent, child, T); geometry_msgs' own TransformStamped in
    a plain container (tf2_msgs, whose TFMessage holds the list, is not on PyPI)."""
    pytest.importorskip("geometry_msgs")
    from types import SimpleNamespace

    from integer_ros.ros.msgs import transform_stamped_msg, transforms_of

    T = transform_from_xyz_rpy([0.3, -0.1, 1.9, 0.02, -0.03, 2.0])
    msg = SimpleNamespace(transforms=[transform_stamped_msg(T, 0, "base_link", "velodyne")])
    [(parent, child, got)] = transforms_of(msg)
    assert (parent, child) == ("base_link", "velodyne")
    assert np.allclose(got, T)


def test_extrinsic_from_tf_without_tf2_msgs_is_a_config_error(ros_env):

    if _tf2_msgs_available():
        pytest.skip("tf2_msgs is installed: node.extrinsic_from_tf is valid here")
    proc, lines = _refused(ros_env, "node.extrinsic_from_tf:=true", "node.base_frame:=base_link")
    assert lines == ["register: error: node.extrinsic_from_tf is true, but tf2_msgs cannot "
                     "be imported: install ros-jazzy-tf2-msgs, or set it false and give "
                     "node.base_T_sensor"], proc.stderr[-2000:]


# --------------------------------------------------------------------------- over DDS

def test_transform_stamped_content():
    pytest.importorskip("geometry_msgs")
    from integer_ros.ros.msgs import matrix_from_pose, transform_stamped_msg

    T = transform_from_xyz_rpy([1.0, -2.0, 0.5, 0.1, -0.2, 1.0])
    msg = transform_stamped_msg(T, 1_500_000_000, "odom", "base_link")
    assert (msg.header.frame_id, msg.child_frame_id) == ("odom", "base_link")
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1, 500_000_000)
    from geometry_msgs.msg import Pose

    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (
        msg.transform.translation.x, msg.transform.translation.y, msg.transform.translation.z)
    pose.orientation = msg.transform.rotation
    assert np.allclose(matrix_from_pose(pose), T)


def _refused(ros_env, *params: str):
    """Start the register node with ``-p`` ``params``; it must exit 2: (process, its
    ``register:`` stderr lines)."""
    import subprocess
    import sys

    args = [a for p in params for a in ("-p", p)]
    proc = subprocess.run([sys.executable, "-m", "integer_ros", "register", "--ros-args", *args],
                          env=ros_env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 2, proc.stderr[-2000:]
    return proc, [ln for ln in proc.stderr.strip().splitlines() if ln.startswith("register:")]


def _tf2_msgs_available() -> bool:
    try:
        import tf2_msgs.msg  # noqa: F401
    except ImportError:
        return False
    return True


def test_publish_tf_true_without_tf2_msgs_is_a_config_error(ros_env):

    if _tf2_msgs_available():
        pytest.skip("tf2_msgs is installed: publish_tf true is valid here")
    proc, lines = _refused(ros_env, "node.publish_tf:=true")
    assert lines == ["register: error: node.publish_tf is true, but tf2_msgs cannot be "
                     "imported: install ros-jazzy-tf2-msgs, or set node.publish_tf to auto "
                     "or false"], proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr


B_SENSOR = [1.2, 0.0, 1.7, 0.0, 0.0, np.pi / 2]  # the LiDAR turned 90 deg left on the roof


@pytest.mark.ros
def test_base_odometry_tf_and_clouds_over_dds(sim_sequence, graph, start_node):
    """Three scans; the node with base_frame base_link and a turned sensor."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from ros_helpers import FAST, merge, read_clouds, reliable, wait_for, wait_ready
    from sensor_msgs.msg import PointCloud2

    from integer_ros.io.pointcloud2 import cloud_from_msg
    from integer_ros.ros.msgs import cloud_to_msg, matrix_from_pose
    from integer_ros.ros.tools.harness import Recorder

    tf_type = None
    if _tf2_msgs_available():
        from tf2_msgs.msg import TFMessage as tf_type
    node = start_node(merge(FAST, {"node": {"base_frame": "base_link", "qos": "reliable",
                                            "base_T_sensor": B_SENSOR, "invert_tf": True,
                                            "queue_size": 10}}))
    g = graph.node
    clouds_in, tf_in = [], []
    g.create_subscription(PointCloud2, "/register/cloud_registered", clouds_in.append,
                          reliable(10))
    if tf_type is not None:
        g.create_subscription(tf_type, "/tf", tf_in.append, reliable(100))
    pub = g.create_publisher(PointCloud2, "/points", reliable(10))
    rec = Recorder(g, lockstep=False, probe=False)
    wait_ready(node, rec, [pub])
    clouds, poses = read_clouds(sim_sequence)
    NS = 1_000_000_000
    for k in range(3):
        pub.publish(cloud_to_msg(clouds[k], stamp_ns=(100 + k) * NS // 10))
    wait_for(lambda: len(rec.run.odometry) >= 3 and len(clouds_in) >= 3, 120,
             "3 odometry messages and registered clouds", node)
    odo = rec.run.odometry[102 * NS // 10].msg
    assert (odo.header.frame_id, odo.child_frame_id) == ("odom", "base_link")
    # ground truth of the base: B T_s0^-1 T_s2 B^-1
    B = transform_from_xyz_rpy(B_SENSOR)
    T_gt = B @ invert(poses[0]) @ poses[2] @ invert(B)
    T = matrix_from_pose(odo.pose.pose)
    assert np.linalg.norm(T[:3, 3] - T_gt[:3, 3]) < 0.3, (T[:3, 3], T_gt[:3, 3])
    # the sim drives along the sensor's x at ~10 m/s: the base's +y with this mounting
    # (within the 0.3 m per 0.1 s scan that the poses are held to: +-3 m/s)
    v = odo.twist.twist.linear
    assert 7.0 < v.y < 13.0 and abs(v.x) < 1.5, (v.x, v.y)
    # the relative pose stays the sensor's T_target_source, in the sensor frame
    rel = rec.run.relative[102 * NS // 10].msg
    assert rel.header.frame_id == "velodyne"
    T_rel_gt = invert(poses[1]) @ poses[2]
    assert np.linalg.norm(matrix_from_pose(rel.pose.pose)[:3, 3] - T_rel_gt[:3, 3]) < 0.3
    # the registered scan: in odom, voxelised, where the base's odometry puts it
    last = clouds_in[-1]
    assert last.header.frame_id == "odom"
    pts = cloud_from_msg(last).points
    assert 100 < len(pts) < len(clouds[2].points)
    # a late RViz gets the last local map (transient local, depth 1) only after asking:
    # nothing was built while nobody listened
    maps = []
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    g.create_subscription(PointCloud2, "/register/local_map", maps.append, latched)
    pub.publish(cloud_to_msg(clouds[3], stamp_ns=103 * NS // 10))
    wait_for(lambda: maps, 60, "a local map", node)
    assert maps[-1].header.frame_id == "odom" and maps[-1].width > 100
    wait_for(lambda: rec.run.diagnostics.get("scans_processed") == "4", 30, "diagnostics", node)
    diag = rec.run.diagnostics
    assert diag["odometry_frame"] == "base_link"
    if tf_type is None:  # auto: said once in the log, and in every diagnostics message
        assert diag["tf"].startswith("off: tf2_msgs cannot be imported")
        log = node.log_path.read_text(errors="replace").splitlines()
        assert len([ln for ln in log if "WARN" in ln and "TF off: tf2_msgs" in ln]) == 1
    else:
        wait_for(lambda: len(tf_in) >= 3, 30, "3 TF messages", node)
        edge = tf_in[-1].transforms[0]
        assert (edge.header.frame_id, edge.child_frame_id) == ("base_link", "odom")  # inverted
    assert node.stop() == 0


@pytest.mark.ros
def test_extrinsic_from_tf_static_over_dds(sim_sequence, graph, start_node):
    """A scan before /tf_static is skipped and counted; then the base odometry uses the
    extrinsic heard there (needs tf2_msgs: a real ROS install)."""
    if not _tf2_msgs_available():
        pytest.skip("tf2_msgs is not installed (not on PyPI): /tf_static cannot be "
                    "published here; the refusal is tested above")
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from ros_helpers import FAST, merge, read_clouds, reliable, wait_for, wait_ready
    from sensor_msgs.msg import PointCloud2
    from tf2_msgs.msg import TFMessage

    from integer_ros.ros.msgs import cloud_to_msg, matrix_from_pose, transform_stamped_msg
    from integer_ros.ros.tools.harness import Recorder

    node = start_node(merge(FAST, {"node": {"base_frame": "base_link", "qos": "reliable",
                                            "extrinsic_from_tf": True, "queue_size": 10}}))
    g = graph.node
    pub = g.create_publisher(PointCloud2, "/points", reliable(10))
    rec = Recorder(g, lockstep=False, probe=False)
    wait_ready(node, rec, [pub])
    clouds, poses = read_clouds(sim_sequence)
    NS = 1_000_000_000
    pub.publish(cloud_to_msg(clouds[0], stamp_ns=100 * NS // 10))
    wait_for(lambda: rec.run.diagnostics.get("waiting_for_extrinsic") == "1", 60,
             "the first scan skipped", node)
    static = g.create_publisher(TFMessage, "/tf_static", QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    B = transform_from_xyz_rpy(B_SENSOR)
    static.publish(TFMessage(transforms=[transform_stamped_msg(B, 0, "base_link", "velodyne")]))
    for k in (1, 2, 3):
        pub.publish(cloud_to_msg(clouds[k], stamp_ns=(100 + k) * NS // 10))
    wait_for(lambda: len(rec.run.odometry) >= 3, 120, "3 odometry messages", node)
    odo = rec.run.odometry[103 * NS // 10].msg
    assert odo.child_frame_id == "base_link"
    T_gt = B @ invert(poses[1]) @ poses[3] @ invert(B)
    T = matrix_from_pose(odo.pose.pose)
    assert np.linalg.norm(T[:3, 3] - T_gt[:3, 3]) < 0.3, (T[:3, 3], T_gt[:3, 3])
    assert rec.run.diagnostics["extrinsic"] == "from /tf_static"
    assert node.stop() == 0


def test_local_map_keeps_the_last_scans_on_one_grid():
    from integer_ros.ros.visual import LocalMap, registered_cloud

    scan = np.random.default_rng(0).uniform(-20, 20, size=(5000, 3)).astype(np.float32)
    T = make_transform(np.eye(3), [100.0, 0.0, 0.0])
    cloud = registered_cloud(T, scan, 1.0)
    assert len(cloud) < len(scan) and np.allclose(cloud.mean(axis=0)[0], 100.0, atol=1.0)
    m = LocalMap(1.0, max_scans=2)
    m.add(cloud)
    m.add(cloud)  # the same place twice: one point per voxel
    assert len(m.points()) == len(cloud)
    m.add(cloud + [1000.0, 0.0, 0.0])
    assert len(m) == 2 and len(m.points()) == 2 * len(cloud)
    m.clear()
    assert len(m.points()) == 0


def test_frames_visual_and_deskew_import_without_rclpy():
    import subprocess
    import sys
    from pathlib import Path

    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('rclpy', 'sensor_msgs', 'geometry_msgs', 'nav_msgs',\n"
        "                                  'tf2_msgs', 'builtin_interfaces'):\n"
        "            raise ImportError('blocked: ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "import integer_ros.ros.frames, integer_ros.ros.visual, integer_ros.registration.deskew\n"
        "print('ok')\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).parents[2],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


def test_node_frame_parameters_validate():
    from integer_ros.config import RegisterNodeConfig, from_dict
    from integer_ros.errors import ConfigError

    cfg = from_dict(RegisterNodeConfig, {"node": {"publish_tf": True}})
    assert cfg.node.publish_tf == "true"  # YAML `publish_tf: true`
    assert from_dict(RegisterNodeConfig, {"node": {"publish_tf": False}}).node.publish_tf == "false"
    assert RegisterNodeConfig().node.publish_tf == "auto"
    with pytest.raises(ConfigError, match="node.publish_tf 'maybe'"):
        from_dict(RegisterNodeConfig, {"node": {"publish_tf": "maybe"}})
    with pytest.raises(ConfigError, match="extrinsic_from_tf needs node.base_frame"):
        from_dict(RegisterNodeConfig, {"node": {"extrinsic_from_tf": True}})
    with pytest.raises(ConfigError, match="base_T_sensor needs 6 numbers"):
        from_dict(RegisterNodeConfig, {"node": {"base_T_sensor": [1.0, 2.0, 3.0]}})
    with pytest.raises(ConfigError, match="expected true/false"):
        from_dict(RegisterNodeConfig, {"node": {"invert_tf": "yes"}})
