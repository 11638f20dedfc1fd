"""Online self-adaptation, the pure core of the ``adapt`` node (no rclpy)."""
