"""The controller nodes, one thin rclpy node per file: messages in, core called, commands out."""
