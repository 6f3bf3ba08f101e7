"""The closed loops without ROS, with the node graph timing, their traces and metrics."""
