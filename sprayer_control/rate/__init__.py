"""The application-rate layer on the flow loop: l/ha, speed, sections, nozzles, maps (ROS-free)."""
