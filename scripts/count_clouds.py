"""Count the PointCloud2 messages a plain rclpy subscriber receives on /points.

    python scripts/count_clouds.py best_effort|reliable SECONDS

With test/ros/plain_driver.py publishing beside it, this measures what reaches a reader
for each cloud size, QoS and Fast DDS profile (docs/ROS_INTERFACE.md, "QoS"). Set
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID, and export
FASTRTPS_DEFAULT_PROFILES_FILE for the side that is to have the profile.
"""

import sys
import time

import rclpy
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import PointCloud2


def main(reliability: str, seconds: float) -> int:
    rclpy.init()
    node = rclpy.create_node("count_clouds")
    qos = QoSProfile(depth=5, history=HistoryPolicy.KEEP_LAST,
                     reliability=(ReliabilityPolicy.BEST_EFFORT if reliability == "best_effort"
                                  else ReliabilityPolicy.RELIABLE))
    stamps: list[int] = []
    node.create_subscription(PointCloud2, "/points", lambda m: stamps.append(m.header.stamp.sec),
                             qos)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    print(f"received {len(stamps)}: stamps {sorted(stamps)}", flush=True)
    node.destroy_node()
    rclpy.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], float(sys.argv[2])))
