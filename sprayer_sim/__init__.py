"""Plants, sensors, field and scenarios to design and test the sprayer loops without a machine."""
