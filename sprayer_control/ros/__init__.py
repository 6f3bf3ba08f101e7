"""The rclpy glue every node shares: main(), parameter declaration, diagnostics messages."""
