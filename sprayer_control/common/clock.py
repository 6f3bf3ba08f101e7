"""Watching the time a loop runs on: jumps back and forward, and a clock that stands still.

ROS-free. On simulated time a node's clock is whatever ``/clock`` says; a loop must survive
every value. :class:`ClockWatch` sees each control instant and names what the clock did.
The documented behaviour of each case (the conditioners and supervisors provide it):

* backwards (a simulation restarted, a bag replayed): samples stamped after the new time
  are not used (they look stamped in the future); the loops go to their stale-input safe
  states until fresh samples stamped on the new time arrive;
* far forward: every sample is older than its timeout; the same safe states until fresh
  samples arrive;
* negative: rclpy cannot represent it; the /clock message is refused and the node keeps its
  last time (:func:`sprayer_control.ros.runner.run` logs it and the node counts it);
* none: the control timer does not run; the node reports that it waits for ``/clock`` on
  wall time.
"""


class ClockWatch:
    """Names the jumps of the control instants.

    period_s: the control period [s]; a gap of more than ``jump_periods`` periods forward
    is a jump.
    """

    def __init__(self, period_s, jump_periods=10):
        self._period_ns = int(round(period_s * 1e9))
        self._jump_ns = jump_periods * self._period_ns
        self._last = None
        self.backward = 0
        self.forward = 0
        self.last_event = None

    def tick(self, t_ns):
        """See the control instant ``t_ns`` [ns]; return a description of a jump, or None."""
        last, self._last = self._last, t_ns
        if last is None:
            return None
        if t_ns < last:
            self.backward += 1
            self.last_event = (f'the clock jumped back by {(last - t_ns) * 1e-9:.3f} s: samples '
                               f'stamped after it are not used')
            return self.last_event
        if t_ns - last > self._jump_ns:
            self.forward += 1
            self.last_event = (f'the clock jumped forward by {(t_ns - last) * 1e-9:.3f} s: '
                               f'older samples are stale')
            return self.last_event
        return None

    def counts(self):
        """Key-values for diagnostics."""
        return {'clock_jumps_back': self.backward, 'clock_jumps_forward': self.forward}
