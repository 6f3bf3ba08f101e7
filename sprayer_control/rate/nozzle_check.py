"""Blocked nozzles: the flow the open nozzles should pass at the measured boom pressure
against the metered flow.

ROS-free. Each open nozzle passes the orifice law of its type at the boom pressure
(:meth:`~sprayer_control.rate.nozzles.NozzleType.flow_lpm`), so ``n`` nozzles at ``p`` should
pass ``n · K · sqrt(p)``. Less metered flow than that, sustained, is nozzles blocked (or a
meter reading low); more is a worn or missing nozzle, a leak after the meter, or a meter
reading high. The check only says so; it does not change the dose (docs/console.md).
"""

from collections import deque
import math


class NozzleCheck:
    """A sustained deviation of the metered flow from the nozzles' orifice law.

    nozzle: the :class:`~sprayer_control.rate.nozzles.NozzleType`; band_pct: the deviation
    tolerated [% of the nozzles' flow]; delay_s: how long it must last beyond the band [s];
    0 band switches the check off.
    """

    def __init__(self, nozzle, band_pct=5.0, delay_s=10.0):
        self.nozzle, self.band_pct, self.delay_s = nozzle, float(band_pct), float(delay_s)
        self.reset()

    def reset(self):
        """Forget the deviation in progress (regulation off, an input missing)."""
        self._since_ns = None
        self._recent = deque()      # (t_ns, ratio, pressure) over the last delay_s
        self._nozzles = 0
        #: True while the deviation has lasted ``delay_s`` beyond the band.
        self.active = False

    def expected_lpm(self, pressure_bar, nozzles):
        """What ``nozzles`` nozzles pass at ``pressure_bar`` [l/min]."""
        return nozzles * self.nozzle.flow_lpm(pressure_bar)

    def update(self, t_ns, metered_lpm, pressure_bar, nozzles):
        """One control instant at ``t_ns`` [ns] with a fresh metered flow [l/min], the boom
        pressure [bar] and the nozzles the meter feeds; any of them None (or no nozzle, or
        no pressure) is not a comparison: the deviation in progress is forgotten."""
        expected = (None if None in (metered_lpm, pressure_bar) or not nozzles
                    else self.expected_lpm(pressure_bar, nozzles))
        if self.band_pct <= 0.0 or not expected or expected <= 0.0:
            self.reset()
            return
        ratio = metered_lpm / expected
        outside = abs(ratio - 1.0) * 100.0 > self.band_pct
        # A deviation that changes sign is another one: it starts again. So is one at another
        # count of open nozzles: after a switch the meter and the boom's lines lag the
        # nozzles for seconds (a valve's latency, a line refilling), and sections opening
        # one after the other at a slanted headland would otherwise add their lags up to a
        # deviation as long as the delay.
        flipped = self._recent and ((ratio > 1.0) != (self._recent[-1][1] > 1.0)
                                    or nozzles != self._nozzles)
        if not outside or flipped:
            self.reset()
        if not outside:
            return
        if self._since_ns is None:
            self._since_ns = t_ns
        self._recent.append((t_ns, ratio, float(pressure_bar)))
        while (t_ns - self._recent[0][0]) * 1e-9 > self.delay_s:
            self._recent.popleft()
        self._nozzles = nozzles
        self.active = (t_ns - self._since_ns) * 1e-9 >= self.delay_s

    @property
    def deviation_pct(self):
        """The mean deviation of the metered flow from the nozzles' over the last
        ``delay_s`` it has been beyond the band [%, negative: less flow], NaN when within
        it."""
        if not self._recent:
            return math.nan
        return 100.0 * (sum(r for _, r, _ in self._recent) / len(self._recent) - 1.0)

    def message(self):
        """The operator's sentence while :attr:`active`, else None: '14 % less flow than 14
        nozzles pass at 2.1 bar: blocked nozzles or a meter fault'."""
        if not self.active:
            return None
        dev = self.deviation_pct
        p = sum(p for _, _, p in self._recent) / len(self._recent)
        what = (f'{self._nozzles} {self.nozzle.name} nozzles pass at {p:.1f} bar')
        if dev < 0.0:
            return f'{-dev:.0f} % less flow than {what}: blocked nozzles or a meter fault'
        return (f'{dev:.0f} % more flow than {what}: a worn or missing nozzle, a leak or a '
                f'meter fault')
