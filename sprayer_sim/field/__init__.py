"""The field the sprayer crosses, ROS-free: terrain profiles and the base motion they give."""
