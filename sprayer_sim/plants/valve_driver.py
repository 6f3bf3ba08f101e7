"""The valve driver's side of a command link: the newest command stamped before now, and its
watchdog (no command for ``timeout_s``: the H-bridge stops, duty 0, the plunger holds)."""

import math

from sprayer_control.common.conditioning import Conditioner, SignalRules


class ValveDriver:
    """Commands [%] in, the duty to hold over the next sample out.

    ``commands`` conditions them (any finite duty with any stamp: the plant saturates it,
    the watchdog ages it); ``watchdog_trips`` counts the stops and ``last_trip_ns`` the
    newest [ns of the node's clock].
    """

    def __init__(self, timeout_s):
        self.commands = Conditioner(SignalRules('valve command', '%', max_skew_s=math.inf))
        self._timeout_ns = int(timeout_s * 1e9)
        self.duty_pct = 0.0
        self.watchdog_trips = 0
        self.last_trip_ns = None

    def duty_at(self, t_ns):
        """The duty [%] at ``t_ns``: the newest command stamped strictly before it, or 0 once
        none came for the timeout (counted as a trip when the driver was driving)."""
        newest = self.commands.latest(t_ns)
        if newest is not None and t_ns - newest.stamp_ns <= self._timeout_ns:
            self.duty_pct = newest.value
        elif self.duty_pct != 0.0:
            self.duty_pct = 0.0
            self.watchdog_trips += 1
            self.last_trip_ns = t_ns
        return self.duty_pct
