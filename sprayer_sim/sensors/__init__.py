"""The simulated sensors, ROS-free: flowmeter and ultrasonic height sensor."""
