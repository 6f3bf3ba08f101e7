"""Plants, sensors and scenarios to design and test the sprayer loops without a machine."""
