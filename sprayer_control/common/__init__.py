"""ROS-free pieces every loop shares: parameter specs, input conditioning, health assessment."""
