"""Controllers of the sprayer loops: ROS-free cores by loop, thin nodes, console scripts."""
