"""The flow loop, ROS-free: polynomial model, GPC, QP solvers, PSF laws, flow controller."""
