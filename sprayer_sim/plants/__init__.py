"""The simulated plants, ROS-free: the flow circuit and the boom with its hydraulics."""
