"""A LiDAR driver as users have them: plain rclpy, Fast DDS defaults, no profile.

``python plain_driver.py TOPIC RELIABILITY COUNT POINTS PERIOD_S``: waits for a
subscriber, lets it settle, then publishes COUNT clouds of POINTS x/y/z/intensity
float32 points (16 bytes each) PERIOD_S apart, stamped 1, 2, ... s.
"""

import sys
import time

import numpy as np
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2, PointField

SETTLE_S = 4.0  # a node.qos auto subscriber re-subscribes within ~1 s of discovery


def cloud(points: int) -> PointCloud2:
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-40, 40, size=(points, 3)).astype(np.float32)
    xyz[:, 2] = rng.uniform(-2, 5, size=points)
    data = np.concatenate([xyz, rng.uniform(0, 1, (points, 1)).astype(np.float32)], axis=1)
    msg = PointCloud2(height=1, width=points, is_bigendian=False, point_step=16,
                      row_step=16 * points, is_dense=True)
    msg.fields = [PointField(name=n, offset=4 * i, datatype=PointField.FLOAT32, count=1)
                  for i, n in enumerate("xyz") ] + [
                  PointField(name="intensity", offset=12, datatype=PointField.FLOAT32, count=1)]
    msg.data = data.tobytes()
    msg.header.frame_id = "velodyne"
    return msg


def main(topic: str, reliability: str, count: int, points: int, period: float) -> int:
    rclpy.init()
    node = rclpy.create_node("plain_driver")
    qos = QoSProfile(depth=10)  # rclpy's default: reliable, keep last 10
    if reliability == "best_effort":
        qos.reliability = ReliabilityPolicy.BEST_EFFORT
    pub = node.create_publisher(PointCloud2, topic, qos)
    msg = cloud(points)
    deadline = time.monotonic() + 120
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.1)
    time.sleep(SETTLE_S)
    for k in range(count):
        msg.header.stamp.sec = k + 1
        pub.publish(msg)
        end = time.monotonic() + period
        while time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
    print(f"published {count} clouds of {len(msg.data)} bytes", flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    a = sys.argv[1:]
    sys.exit(main(a[0], a[1], int(a[2]), int(a[3]), float(a[4])))
