"""Scenarios on an integer-nanosecond time base: setpoint schedules of the seed runs."""
