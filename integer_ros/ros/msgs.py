"""Conversions at the edge: rclpy messages <-> the core's numpy types.

- ``PointCloud2`` <-> :class:`~integer_ros.io.cloud.Cloud` (the layout logic lives in the
  ROS-free :mod:`integer_ros.io.pointcloud2`; this module only builds rclpy messages);
- 4x4 ``T`` <-> ``Pose``; ``PoseWithCovarianceStamped``, ``Odometry``, ``PoseStamped``;
- stamps: integer nanoseconds <-> ``builtin_interfaces/Time``.
"""

from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseStamped, PoseWithCovarianceStamped, TransformStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import PointCloud2, PointField

from integer_ros.geometry import make_transform, matrix_from_quaternion, quaternion_from_matrix
from integer_ros.io.cloud import Cloud
from integer_ros.io.pointcloud2 import cloud_from_msg, encode_fields

NS = 1_000_000_000

__all__ = ["cloud_from_msg", "cloud_to_msg", "stamp_to_ns", "ns_to_stamp", "pose_from_matrix",
           "matrix_from_pose", "relative_pose_msg", "odometry_msg", "pose_stamped_msg",
           "covariance_from_msg", "transform_stamped_msg", "tf_message_type", "points_msg"]


def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * NS + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    ns = int(ns)
    return Time(sec=ns // NS, nanosec=ns % NS)


def cloud_to_msg(cloud: Cloud, frame_id: str | None = None,
                 stamp_ns: int | None = None) -> PointCloud2:
    """A dense, height-1 PointCloud2 (x y z intensity float32, + time/ring when present)."""
    fields, point_step, data = encode_fields(cloud)
    msg = PointCloud2()
    msg.header.frame_id = cloud.frame_id if frame_id is None else frame_id
    msg.header.stamp = ns_to_stamp(cloud.stamp_ns if stamp_ns is None else stamp_ns)
    msg.height, msg.width = 1, len(cloud)
    msg.fields = [PointField(name=n, offset=o, datatype=d, count=c) for n, o, d, c in fields]
    msg.is_bigendian = False
    msg.point_step, msg.row_step = point_step, point_step * len(cloud)
    msg.data = data
    msg.is_dense = bool(np.isfinite(cloud.points).all())
    return msg


def pose_from_matrix(T: np.ndarray) -> Pose:
    q = quaternion_from_matrix(T[:3, :3])
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in T[:3, 3])
    (pose.orientation.x, pose.orientation.y, pose.orientation.z,
     pose.orientation.w) = (float(v) for v in q)
    return pose


def matrix_from_pose(pose: Pose) -> np.ndarray:
    q, p = pose.orientation, pose.position
    return make_transform(matrix_from_quaternion([q.x, q.y, q.z, q.w]), [p.x, p.y, p.z])


def _covariance_list(cov: np.ndarray) -> list[float]:
    return [float(v) for v in np.asarray(cov, dtype=np.float64).reshape(36)]


def covariance_from_msg(msg: PoseWithCovarianceStamped | Odometry) -> np.ndarray:
    return np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6)


def relative_pose_msg(T_target_source: np.ndarray, cov: np.ndarray, stamp_ns: int,
                      frame_id: str) -> PoseWithCovarianceStamped:
    """``T_target_source`` stamped with the source scan's stamp, in the sensor frame."""
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.pose.pose = pose_from_matrix(T_target_source)
    msg.pose.covariance = _covariance_list(cov)
    return msg


def odometry_msg(T_odom_sensor: np.ndarray, cov: np.ndarray, stamp_ns: int, odom_frame: str,
                 child_frame: str, linear: np.ndarray | None = None,
                 angular: np.ndarray | None = None,
                 twist_cov: np.ndarray | None = None) -> Odometry:
    """Pose of ``child_frame`` in ``odom_frame``; twist in ``child_frame``."""
    msg = Odometry()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = odom_frame
    msg.child_frame_id = child_frame
    msg.pose.pose = pose_from_matrix(T_odom_sensor)
    msg.pose.covariance = _covariance_list(cov)
    if linear is not None:
        msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.linear.z = (
            float(v) for v in linear)
    if angular is not None:
        msg.twist.twist.angular.x, msg.twist.twist.angular.y, msg.twist.twist.angular.z = (
            float(v) for v in angular)
    if twist_cov is not None:
        msg.twist.covariance = _covariance_list(twist_cov)
    return msg


def transform_stamped_msg(T_parent_child: np.ndarray, stamp_ns: int, parent: str,
                          child: str) -> TransformStamped:
    """One TF edge: the pose of ``child`` in ``parent``."""
    msg = TransformStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id, msg.child_frame_id = parent, child
    pose = pose_from_matrix(T_parent_child)
    msg.transform.translation.x, msg.transform.translation.y, msg.transform.translation.z = (
        pose.position.x, pose.position.y, pose.position.z)
    msg.transform.rotation = pose.orientation
    return msg


def tf_message_type():
    """``tf2_msgs/TFMessage``, or None where tf2_msgs is not installed."""
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    return TFMessage


def transforms_of(msg) -> list[tuple[str, str, np.ndarray]]:
    """``(parent, child, T_parent_child)`` of every transform in a TFMessage."""
    out = []
    for t in msg.transforms:
        q, p = t.transform.rotation, t.transform.translation
        T = make_transform(matrix_from_quaternion([q.x, q.y, q.z, q.w]), [p.x, p.y, p.z])
        out.append((t.header.frame_id, t.child_frame_id, T))
    return out


def points_msg(points: np.ndarray, frame_id: str, stamp_ns: int) -> PointCloud2:
    """x y z float32 PointCloud2 of ``points`` (N, 3), e.g. a cloud in ``odom``."""
    return cloud_to_msg(Cloud(np.asarray(points, dtype=np.float32)), frame_id, stamp_ns)


def pose_stamped_msg(T: np.ndarray, stamp_ns: int, frame_id: str) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    msg.pose = pose_from_matrix(T)
    return msg


def diagnostic_status(node, level, what: str, message: str, values: dict) -> DiagnosticStatus:
    """One node's status for /diagnostics: name "<namespace/node>: <what>" (the full
    name, so that two namespaced instances stay apart), every value as a string."""
    return DiagnosticStatus(level=level, name=f"{node.get_fully_qualified_name()}: {what}",
                            message=message,
                            hardware_id=node.get_fully_qualified_name(),
                            values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])


def diagnostic_array(node, statuses: list[DiagnosticStatus]) -> DiagnosticArray:
    """The statuses stamped with the node's clock, ready to publish."""
    msg = DiagnosticArray(status=statuses)
    msg.header.stamp = node.get_clock().now().to_msg()
    return msg
