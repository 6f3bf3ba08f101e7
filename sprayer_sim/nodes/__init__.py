"""The simulator nodes, one thin rclpy node per file: plants, sensors and the lock-step clock."""
