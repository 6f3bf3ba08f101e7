"""The boom-height loop, ROS-free: plant models, cascade controller, analysis, tuning."""
