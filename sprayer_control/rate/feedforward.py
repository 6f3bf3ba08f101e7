"""The valve moved straight to where the need is: feedforward from the valve's static map,
the flow GPC as the correction of the map's error.

A change of speed, sections or zone changes the flow the nozzles need at once; a loop on the
flowmeter alone waits for the meter's lag and delay. The circuit's static map (the metered
flow at each valve position with a given number of nozzles open: the plant model's, or one
identified on the machine) says where the valve must be for a need, so the valve is driven
there at once, at its own travel rate, with the planned changes ahead met on time (the move
centred on the change, see :meth:`ValveFeedforward.target`).

The GPC works on the deviation. With ``x`` the valve position (its sensor's reading, or an
estimate integrating the commanded duty through the valve's travel rate), ``F`` the map and
``q_c`` the correction [l/min], the valve is aimed at ``F^-1(need + q_c)`` and the GPC is
handed ``y - M[F(x) - q_c]``, M the flowmeter's lag and delay: what the reading says the
map got wrong. That is zero when the map is right, whatever the valve is doing (a move
the feedforward makes is no disturbance to it), and ``M[q_c]`` plus the map's error when
it is not. The GPC's input v [%] moves the correction as the duty moves the flow in the
design model (``q_c += s v``, s the model's flow slope per % and sample), so the design
model and the rules' weights apply unchanged, at every operating point: the map carries
the valve's gain change over the window, the GPC sees one plant.

ROS-free. :class:`ValveMap` is the map; :class:`FeedforwardFlowController` is a
:class:`~sprayer_control.flow.controller.FlowController` whose step runs the feedforward
and the GPC on the deviation; the :class:`~sprayer_control.rate.supervisor.RateSupervisor`
gives it, each instant, the needs ahead, the open nozzles ahead and the position.
"""

from collections import deque
import itertools
import math

import numpy as np

from sprayer_control.common.params import ParamSpec
from sprayer_control.flow.controller import FlowController, FlowStep
from sprayer_control.flow.model import PolySimulator
from sprayer_control.flow.schedule import open_widths
from sprayer_control.flow.valve_map import ValveMap  # noqa: F401 (the feedforward's map)
from sprayer_control.rate.circuit import flow_split

FEEDFORWARD_PARAMS = (
    ParamSpec('feedforward', False, 'Drive the valve straight to the position the valve map '
              'gives for the need (and the planned needs ahead), the flow GPC correcting the '
              'map\'s error; needs valve_map_*.'),
    ParamSpec('valve_map_position', (), 'Valve map: valve positions (0-1, ascending) at '
              'which valve_map_flow_lpm is given.'),
    ParamSpec('valve_map_open_nozzles', (), 'Valve map: the open nozzle counts it is given '
              'for, ascending (the nearest is used).'),
    ParamSpec('valve_map_flow_lpm', (), 'Valve map: the metered flow at each position, one '
              'row of len(valve_map_position) per valve_map_open_nozzles entry, rows one '
              'after the other, ascending along each row [l/min].'),
    ParamSpec('valve_full_travel_s', 7.0, 'The valve\'s full travel at 100 % duty [s].',
              lo=0.01, hi=1e3),
    ParamSpec('valve_dead_band_pct', 0.0, 'The valve drive\'s dead band: a duty of at most '
              'this does not move the valve, beyond it the speed scales so that 100 % gives '
              'the full travel rate (sprayer-valve-sweep identifies it) [%].', lo=0.0,
              hi=50.0),
    ParamSpec('valve_position_source', 'estimate', 'The valve position: sensor (the valve '
              'position topic) or estimate (the commanded duty integrated through the '
              'valve\'s travel rate; also while the sensor is stale).',
              choices=('sensor', 'estimate'), read_only=True),
    ParamSpec('valve_travel_rad', 94.2, 'The plunger\'s travel, closed to open, the position '
              'sensor\'s full scale [rad].', lo=1e-6, hi=1e6),
    ParamSpec('section_latency_s', 0.3, 'Section valves switch this long after their '
              'command: the feedforward aims at the planned switch [s].', lo=0.0, hi=60.0),
)


#: Positions at which :func:`valve_map_of` tabulates a circuit's map.
MAP_POINTS = 201


def subset_with(sections, nozzles):
    """Section states (left to right) opening exactly ``nozzles`` nozzles (a subset sum:
    the first found section by section, without listing the 2^N states)."""
    found = {0: ()}
    for n in sections:
        step = {}
        for total, states in found.items():
            step.setdefault(total, states + (False,))
            step.setdefault(total + int(n), states + (True,))
        found = step
    if nozzles not in found or nozzles <= 0:
        raise ValueError(f'no section states open {nozzles} nozzles')
    return found[nozzles]


def valve_map_of(circuit, error=0.0, points=MAP_POINTS):
    """The static map of a :class:`~sprayer_control.rate.circuit.Circuit` (the model the
    simulator runs): the metered flow at ``points`` valve positions for every open width;
    ``error``: every flow off by this fraction (0.15: the map reads 15 % high)."""
    x = np.linspace(0.0, 1.0, points)
    widths = open_widths(circuit.layout.sections)
    rows = []
    for n in widths:
        states = subset_with(circuit.layout.sections, n)
        q = np.array([flow_split(circuit, xi, states).meter_true_lpm for xi in x])
        rows.append(np.maximum.accumulate(q))
    return ValveMap(x, widths, np.array(rows) * (1.0 + error))


def model_slope(model, samples=200):
    """The design model's flow slope per % of duty and sample once its transient is over
    [l/min per % per sample]: how fast a held duty moves the flow."""
    sim = PolySimulator(model)
    y = [sim.step(1.0) for _ in range(samples)]
    return float(y[-1] - y[-2])


class ValveFeedforward:
    """The valve's target position and duty from the needs ahead, and the position estimate.

    ts_s: sample time [s]; full_travel_s: the valve's full travel at 100 % duty [s]; u_max:
    the largest duty [%]; dead_band_pct: the drive's dead band d [%] (the plunger's speed is
    ``(|D| - d) / (100 - d)`` of its full speed beyond it, 0 within it: the drive's law,
    :meth:`~sprayer_control.rate.circuit.Circuit.plunger_speed_rad_s`). :meth:`target` aims
    the valve; :meth:`duty` drives it there through the inverse of the drive's law.
    """

    def __init__(self, valve_map, ts_s, full_travel_s, u_max=100.0, dead_band_pct=0.0):
        self.map = valve_map
        self.ts_s, self.full_travel_s, self.u_max = float(ts_s), float(full_travel_s), u_max
        self.dead_band_pct = float(dead_band_pct)
        if not 0.0 <= self.dead_band_pct < min(self.u_max, 100.0):
            raise ValueError(f'valve_dead_band_pct must be in [0, {min(self.u_max, 100.0):g}) '
                             f'(below the largest duty), got {dead_band_pct}')
        #: Travel per sample at 100 % duty (0-1).
        self.full_rate = self.ts_s / self.full_travel_s
        #: Travel per sample at the largest duty (0-1).
        self.rate = self.full_rate * self._speed(self.u_max)

    def _speed(self, duty_pct):
        """The plunger's speed at ``duty_pct`` as a fraction of its full speed (signed)."""
        d = self.dead_band_pct
        beyond = max(abs(duty_pct) - d, 0.0)
        return float(np.copysign(beyond / (100.0 - d), duty_pct))

    def target(self, needs_lpm, nozzles):
        """The position to be at the next instant for the needs at the next instants
        ``needs_lpm`` (shape (H,)) with ``nozzles`` open then (shape (H,)).

        A move the valve needs T samples for is best centred on the change it serves: it
        starts T/2 before it. The positions ahead limited backwards in time at twice the
        valve's rate reach each change of the need on time from T/2 before it; the valve,
        following them at its own rate, is half-way at the change and there T/2 after it.
        None when no section is open at any of them.
        """
        p = [self.map.position_for(q, n) if n > 0 else None for q, n in zip(needs_lpm, nozzles)]
        valid = [x for x in p if x is not None]
        if not valid:
            return None
        # With every section closed the valve holds: an instant with none open keeps the
        # position of the last one with some (before the first: the first's).
        last = valid[0]
        for j, x in enumerate(p):
            last = p[j] = last if x is None else x
        step = 2.0 * self.rate
        b = p[-1]
        for pj in reversed(p[:-1]):
            b = min(max(pj, b - step), b + step)
        return b

    def duty(self, target, position):
        """The duty [%] that takes the valve from ``position`` to ``target`` in one sample,
        within the duty's bounds: the speed fraction the move needs, through the inverse of
        the drive's law (``d + |f| (100 - d)``, the sign of the move; 0 for none). A target
        at an end of the travel drives the valve into its stop: an estimated position that
        believes it there already may be short of it, and at the stop the estimate is right
        again."""
        if target >= 1.0:
            return self.u_max
        if target <= 0.0:
            return -self.u_max
        f = (target - position) / self.full_rate
        if f == 0.0:
            return 0.0
        d = self.dead_band_pct
        return float(np.copysign(min(d + abs(f) * (100.0 - d), self.u_max), f))

    def advance(self, position, duty_pct):
        """The position one sample after ``position`` with ``duty_pct`` held (0-1), through
        the drive's law."""
        return float(np.clip(position + self._speed(duty_pct) * self.full_rate, 0.0, 1.0))


class FeedforwardFlowController(FlowController):
    """The flow GPC as the correction of a valve feedforward (module docstring).

    config: :data:`~sprayer_control.flow.controller.FLOW_CONTROLLER_PARAMS` values (the GPC
    on the deviation: its design model and weights as for the duty); valve_map: the
    :class:`ValveMap`; full_travel_s: the valve's travel time [s]; meter_lag_s: the
    flowmeter's time constant [s] (its delay is the model's ``model_delay``); position0:
    the valve's position at the start (0-1, None: where the map puts the last need ahead
    at the first regulated instant, the valve taken to be set for the job);
    dead_band_pct: the valve drive's dead band [%] (:class:`ValveFeedforward`).
    Before each :meth:`step` the owner calls :meth:`set_context`.
    """

    def __init__(self, config, valve_map, full_travel_s, meter_lag_s, position0=None,
                 dead_band_pct=0.0):
        super().__init__(config)
        c = self.config
        self.feedforward = ValveFeedforward(valve_map, c['sample_time_s'], full_travel_s,
                                            min(abs(c['u_min_pct']), abs(c['u_max_pct'])),
                                            dead_band_pct)
        self.slope = model_slope(self.parts.design.model)
        self.meter_lag_s = float(meter_lag_s)
        self.delay = int(c['model_delay'])
        #: The position estimate (0-1), the correction [l/min], the map's flow less the
        #: correction over the last intervals (what the meter should read, before its lag),
        #: each interval's pieces (at the piece's start, at its end [l/min], and the meter's
        #: lag over it, :meth:`_piece`).
        self.position = position0
        self.correction_lpm = 0.0
        self._predicted = deque(maxlen=self.delay + int(8 * meter_lag_s /
                                                        c['sample_time_s']) + 4)
        #: The open nozzles over the interval from now: ((from fraction, count), ...).
        self._pieces = None
        self._needs = self._nozzles = None
        self._reading = None
        #: The target position of the last step (0-1).
        self.target = None
        self._duty = 0.0
        #: Does the meter's model follow the flow (regulating, or every section closed
        #: since it last did)?
        self._tracking = False

    def set_context(self, needs_lpm, nozzles, position=None, nozzles_now=None):
        """The needs at the next instants k+1 ... k+H [l/min] and the open nozzles then
        (shape (H,)), a position reading (0-1, None: the estimate), and the nozzles open
        from now to k+1 (None: those the last context had open at k+1): a count, or the
        pieces ``[(0.0, n0), (f1, n1), ...]`` of a section switching between the instants
        (from the fraction f of the interval on, n open; a section control stepping faster
        than this loop)."""
        self._needs = np.asarray(needs_lpm, dtype=float)
        self._nozzles = np.asarray(nozzles, dtype=float)
        self._reading = position
        if nozzles_now is not None:
            self._pieces = (tuple((float(f), float(n)) for f, n in nozzles_now)
                            if np.ndim(nozzles_now) else ((0.0, float(nozzles_now)),))

    @property
    def _nozzles_now(self):
        """The most nozzles open over the interval from now (None before the first)."""
        return None if self._pieces is None else max(n for _, n in self._pieces)

    def _piece(self, a, b, f):
        """A booked piece: the flow ``a`` at its start and ``b`` at its end [l/min] over
        the share ``f`` of an interval, with the meter's lag over it, computed once: the
        decay ``e_f`` of the meter's state and ``c_f``, the ramp's share of it (a ramp
        from a to b leaves the state at ``b + (state - a) e_f - (b - a) c_f``)."""
        lag, ts = self.meter_lag_s, self.config['sample_time_s']
        if f < 1.0:
            e_f = math.exp(-f * ts / lag) if lag > 0.0 else 0.0
            c_f = lag / (f * ts) * (1.0 - e_f) if lag > 0.0 else 0.0
        else:
            e_f = math.exp(-ts / lag) if lag > 0.0 else 0.0
            c_f = lag / ts * (1.0 - e_f)
        return a, b, e_f, c_f

    def _expected_reading(self):
        """What the meter should read now if the map were right: M[F(x) - q_c], the meter's
        lag exact for the flow ramping with the valve over each interval and stepping at
        the section switches between them."""
        if not self._predicted:
            return None
        state = self._predicted[0][0][0]
        # The reading now is the meter's state ``delay`` intervals back: the intervals
        # after it are not needed.
        for pieces in itertools.islice(self._predicted,
                                       max(len(self._predicted) - self.delay, 1)):
            for a, b, e_f, c_f in pieces:
                state = b + (state - a) * e_f - (b - a) * c_f
        return float(state)

    def _record(self, start, nozzles_next):
        """Book the interval to the next instant: the valve from ``start`` to its position
        then, with the nozzles open over it; ``nozzles_next`` opens from then."""
        pieces = ((0.0, nozzles_next),) if self._pieces is None else self._pieces
        flow = self.feedforward.map.flow
        booked = []
        for i, (f0, n) in enumerate(pieces):
            f1 = pieces[i + 1][0] if i + 1 < len(pieces) else 1.0
            if f1 <= f0:
                continue
            # With every section closed nothing flows, whatever the map's error; the valve
            # moves evenly over the interval.
            error = self.correction_lpm if n > 0 else 0.0
            booked.append(self._piece(flow(start + f0 * (self.position - start), n) - error,
                                      flow(start + f1 * (self.position - start), n) - error,
                                      f1 - f0))
        self._predicted.append(tuple(booked))
        self._pieces = ((0.0, nozzles_next),)

    def _closed_until_ahead(self):
        """Every section closed from now to the next instant (the context's), and some open
        at an instant ahead."""
        return (self._nozzles_now == 0 and self._nozzles is not None
                and bool(np.any(self._nozzles > 0)))

    def step(self, setpoint_lpm, flow_lpm, stale=False, future_lpm=None):
        """One instant: the feedforward's duty with the GPC's correction (see
        :meth:`FlowController.step` for the modes and the refusals)."""
        if flow_lpm is not None and not 0.0 <= flow_lpm <= self.config['max_flow_lpm']:
            raise ValueError(f'the flow measurement must be finite and within [0, max_flow_lpm = '
                             f'{self.config["max_flow_lpm"]:g}] l/min, got {flow_lpm}')
        if self._reading is not None:
            self.position = float(self._reading)
        nozzles_next = self._nozzles[0] if self._nozzles is not None else 0
        if self.position is None:
            if setpoint_lpm is None or nozzles_next <= 0 or flow_lpm is None:
                # No estimate before the first regulated instant: the valve holds. With
                # every section closed the map's flow is 0 wherever the valve is.
                self.gpc.stop(0.0)
                self._duty = 0.0
                if nozzles_next <= 0:
                    self._predicted.append((self._piece(0.0, 0.0, 1.0),))
                    self._pieces = ((0.0, nozzles_next),)
                return FlowStep(0.0, 'hold_no_setpoint' if setpoint_lpm is None else
                                'hold_no_measurement', setpoint_lpm, flow_lpm)
            # Without a sensor the valve is taken to be set for the job: where the map puts
            # the last need ahead (the planned working point once the sections are open;
            # with no plan, the need now). The GPC corrects what that assumed wrong, as it
            # corrects the map.
            last = self._nozzles[-1] > 0
            self.position = self.feedforward.map.position_for(
                self._needs[-1] if last else self._needs[0],
                self._nozzles[-1] if last else nozzles_next)
        expected = self._expected_reading()
        mode = 'control'
        if flow_lpm is None and (stale or not self.gpc.initialized):
            self.gpc.stop(0.0)
            duty = 0.0
            step = FlowStep(0.0, 'fault_stale_measurement' if stale else
                            'hold_no_measurement', setpoint_lpm, None)
        else:
            deviation = 0.0
            if flow_lpm is None:
                deviation, mode = self.gpc.predicted_measurement(), 'control_predicted'
            elif expected is not None:
                deviation = flow_lpm - expected
            if setpoint_lpm is None:
                self.gpc.hold(deviation, 0.0)
                duty = 0.0
                if self._closed_until_ahead():
                    # Every section closed, some open ahead: nothing flows, so the valve is
                    # set now for the flow they will need, not after they have opened.
                    self.target = self.feedforward.target(self._needs + self.correction_lpm,
                                                          self._nozzles)
                    duty = self.feedforward.duty(self.target, self.position)
                step = FlowStep(duty, 'hold_no_setpoint', None, flow_lpm)
                # Closed, or closing (commanded closed, the valves still open for their
                # latency, the valve held): the flow stays known.
                self._tracking = self._tracking and (self._nozzles_now == 0
                                                     or nozzles_next <= 0)
                if flow_lpm is not None and not self._tracking:
                    # Not regulating: the meter is taken at rest at its reading, so that
                    # regulation resumes from what it shows, not from what the map assumed
                    # of states the loop may not have known (before the first section
                    # message every section is taken open). But every section closing or
                    # closed after regulation is a flow known, none, from a flow known: the
                    # meter's model runs on (its lag decaying to 0), so that a boom
                    # reopened before the meter has settled (a headland turn) is not read
                    # as the map's error.
                    self._predicted.clear()
                    self._predicted.append((self._piece(float(flow_lpm), float(flow_lpm),
                                                        1.0),))
            else:
                self._tracking = True
                result = self.gpc.step(0.0, deviation)
                self.correction_lpm += self.slope * result.u
                needs = self._needs + self.correction_lpm
                self.target = self.feedforward.target(needs, self._nozzles)
                duty = (0.0 if self.target is None else
                        self.feedforward.duty(self.target, self.position))
                step = FlowStep(duty, mode, float(setpoint_lpm), flow_lpm, result)
        self._duty = duty
        start, self.position = self.position, self.feedforward.advance(self.position, duty)
        self._record(start, nozzles_next)
        return step

    @property
    def duty_pct(self):
        """The last applied duty [%] (the GPC's own input is the correction's rate)."""
        return self._duty
