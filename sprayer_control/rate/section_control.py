"""Automatic section control: each boom section's valve from the pose, the field boundary and
the coverage map, each switch issued its valve's latency ahead, with the operator's
override and the switches planned ahead for the rate loop's preview.

ROS-free. :class:`SectionControl` is the core (the ``section_controller`` node and the
ROS-free field measure both call it); :class:`SectionSupervisor` adds the conditioned pose,
the coverage file and the health for the node.

**Rule.** A section's *strip ahead* is the rectangle its width sweeps over one control period
from where its nozzles will be once a switch issued now takes effect, moved on by half a
period: ``v · (τ + T/2)`` ahead for a close, ``v · (τ - T/2)`` for an open, at the current
speed v along the guidance line (:class:`~sprayer_control.rate.guidance.GuidancePath`, the
planned path) while the vehicle is on it, else on the arc of the current heading and turn
rate, τ the valve's closing or opening
latency, T the control period. Across the section, the share of its width over sprayed area
or outside the boundary is ``f``; the strip is *bad* when ``f > overlap_pct`` at every
station along it. An open section closes when its closing strip is bad (and, if the opening
strip starts further ahead, also that one: else it would be reopened at once); a closed one
opens when its opening strip is not (and, if the closing strip starts further ahead,
neither that one). A decision taken every T reaches an edge up to a period after the
nozzles do; the whole period's strip from ``v · τ`` would land every close in
[edge, edge + v · T) and every open in (edge - v · T, edge], overlap at each switch, v · T / 2
on average. Moved on by half a period it lands each in [edge - v · T / 2, edge + v · T / 2):
on average on the edge, a quarter of the overlap left and as much skip as overlap, v · T / 8
each (docs/section-control.md); an open valve faster than T / 2 is looked at from the boom
itself, its opens in (edge - v · (T - τ), edge + v · τ].

**Valves.** The commanded states switch after each valve's latency (a command back before
then cancels, as :meth:`sprayer_sim.plants.sprayer.SprayerPlant.command_sections` does); the
coverage is painted with the states that held, between the control instants and split at
each switch. No automatic switch is commanded that the rule, read on at the control
instants within the valve's latency (:meth:`SectionControl.rule`), would take back before
the valve made it; and a section whose switch is still pending keeps its command until the
valve has made it (a dwell). So no switch is cancelled: the valves make every switch
commanded, a latency after its command, as the rate loop's preview and the planned
switches take them to.

**Override.** Per section and for all: 'on', 'off' or 'auto'. Frame: x east, y north [m],
heading from x counter-clockwise [rad], sections from the left (REP 103).
"""

from dataclasses import dataclass
import math
import os

import numpy as np

from sprayer_control.common.conditioning import Conditioner
from sprayer_control.common.health import Health, OK, WARN
from sprayer_control.common.params import merged, ParamSpec, Reconfigurable
from sprayer_control.flow.controller import FLOW_CONTROLLER_PARAMS
from sprayer_control.rate.controller import RATE_PARAMS, layout_from_config
from sprayer_control.rate.coverage import boundary_from_geojson, CoverageMap
from sprayer_control.rate.guidance import GUIDANCE_TOLERANCE_M, GuidancePath
from sprayer_control.rate.supervisor import INPUT_PARAMS, pose_rules, speed_rules

#: Override modes of a section.
MODES = ('auto', 'on', 'off')

#: The share of a section's width allowed over sprayed area before it closes [%]: the
#: node's default and the core's.
OVERLAP_PCT = 70.0

_SHARED = {s.name: s for s in RATE_PARAMS + INPUT_PARAMS + FLOW_CONTROLLER_PARAMS}
SECTION_CONTROL_PARAMS = tuple(_SHARED[n] for n in (
    'section_nozzles', 'nozzle_spacing_m', 'max_stamp_skew_s', 'vehicle_frame_id',
    'max_speed_kmh', 'max_accel_m_s2', 'speed_timeout_s', 'pose_tolerance_m')) + (
    ParamSpec('sample_time_s', 0.1, 'Control period: the look-ahead is evaluated and '
              'sections/state published this often [s].', lo=1e-3, hi=10.0, read_only=True),
    ParamSpec('map_frame_id', 'map', 'The field\'s frame (boundary and coverage): the '
              'header.frame_id of vehicle/odom must be this for its pose to be used.'),
    ParamSpec('pose_timeout_s', 1.0, 'A vehicle pose older than this is stale: the automatic '
              'sections hold and /diagnostics WARNs [s].', lo=1e-3, hi=3600.0),
    ParamSpec('boundary_file', '', 'Field boundary: a GeoJSON Polygon (holes: obstacles) in '
              'map_frame_id (x east, y north, metres); required.', read_only=True),
    ParamSpec('coverage_file', '', 'Where the coverage map is saved (.npz) every '
              'coverage_save_period_s and when the node stops, and restored from at start-up '
              '(a map of another grid is refused); empty: not kept.', read_only=True),
    ParamSpec('coverage_resolution_m', 0.25, 'Cell size of the coverage raster [m].',
              lo=0.01, hi=10.0, read_only=True),
    ParamSpec('coverage_save_period_s', 10.0, 'Save the coverage map this often [s].',
              lo=0.1, hi=3600.0),
    ParamSpec('overlap_pct', OVERLAP_PCT, 'Share of a section\'s width allowed over sprayed '
              'area or outside the boundary before it closes (0: close at the first cell, '
              '100: only when all of it is) [%].', lo=0.0, hi=100.0),
    ParamSpec('section_open_latency_s', 0.3, 'Section valve opening latency: open switches are '
              'issued this long ahead [s].', lo=0.0, hi=10.0),
    ParamSpec('section_close_latency_s', 0.3, 'Section valve closing latency: close switches '
              'are issued this long ahead [s].', lo=0.0, hi=10.0),
    ParamSpec('min_speed_kmh', 1.0, 'Below this speed the sections hold their states (no '
              'look-ahead at a standstill) [km/h].', lo=0.0, hi=100.0),
    ParamSpec('guidance_tolerance_m', GUIDANCE_TOLERANCE_M, 'With a guidance line (the '
              'planned path the vehicle follows, field/guidance): the strips ahead are read '
              'along it while the vehicle is within this of it (and heading its way), else '
              'on the arc of the turn rate [m].', lo=0.0, hi=100.0),
    ParamSpec('plan_horizon_s', 6.0, 'How far ahead the planned switches (sections/plan) '
              'are computed [s].', lo=0.0, hi=60.0),
)


class ValveModel:
    """The section valves after their latencies: ``actual`` states and the ``pending``
    switches ((target, due_s) or None per section)."""

    def __init__(self, states, open_latency_s, close_latency_s):
        self.actual = tuple(bool(s) for s in states)
        self.pending = [None] * len(self.actual)
        self.latency = {True: float(open_latency_s), False: float(close_latency_s)}

    def command(self, states, t_s):
        """Command ``states`` at ``t_s`` [s]: each differing section switches a latency
        later; a command back before then cancels; a repeat keeps the earlier time."""
        for i, target in enumerate(states):
            if target == self.actual[i]:
                self.pending[i] = None
            elif self.pending[i] is None or self.pending[i][0] != target:
                self.pending[i] = (bool(target), t_s + self.latency[bool(target)])

    def next_due(self, until_s):
        """The earliest switch due at or before ``until_s`` [s], or None."""
        due = [p[1] for p in self.pending if p is not None and p[1] <= until_s + 1e-12]
        return min(due) if due else None

    def switch(self, t_s):
        """Apply the switches due by ``t_s``; return the actual states."""
        states = list(self.actual)
        for i, p in enumerate(self.pending):
            if p is not None and p[1] <= t_s + 1e-12:
                states[i], self.pending[i] = p[0], None
        self.actual = tuple(states)
        return self.actual


def _arc(x_m, y_m, heading_rad, speed_m_s, yaw_rate_rad_s, times_s):
    """(x, y, heading) of a pose moved on by ``times_s`` (array) [s] at ``speed_m_s`` turning
    at ``yaw_rate_rad_s`` (an arc of constant curvature; straight when it is 0)."""
    taus = np.asarray(times_s, dtype=float)
    h = heading_rad + yaw_rate_rad_s * taus
    if abs(yaw_rate_rad_s) < 1e-9:
        return (x_m + speed_m_s * taus * math.cos(heading_rad),
                y_m + speed_m_s * taus * math.sin(heading_rad), h)
    r = speed_m_s / yaw_rate_rad_s
    return (x_m + r * (np.sin(h) - math.sin(heading_rad)),
            y_m - r * (np.cos(h) - math.cos(heading_rad)), h)


def pose_at(pose, age_s, speed_m_s, yaw_rate_rad_s):
    """A pose (x [m], y [m], heading [rad]) measured ``age_s`` [s] ago, moved on to now on
    the arc of ``speed_m_s`` [m/s] and ``yaw_rate_rad_s`` [rad/s]: a fix arrives a
    transport and a tick late, a metre at 12 km/h and 0.3 s, and the switches are placed
    from where the boom is. An age <= 0 leaves the pose as it is."""
    if age_s <= 0.0:
        return tuple(float(v) for v in pose)
    x, y, h = _arc(*pose, speed_m_s, yaw_rate_rad_s, [age_s])
    return float(x[0]), float(y[0]), float(h[0])


def section_samples(layout, step_m):
    """Each section of ``layout`` (a BoomLayout) across the boom, left of the centre
    positive, in section order: (left edges (n,), right edges (n,) [m], the sample points
    across every section in turn, the centres of sub-stretches of at most ``step_m`` [m],
    shape (sum of counts,), each section's count of them (n,), and where each section's
    run of them starts (n,))."""
    offsets = layout.section_offsets_m()
    widths = [layout.section_width_m(i) for i in range(layout.count)]
    left = np.array([o + w / 2.0 for o, w in zip(offsets, widths)])
    right = np.array([o - w / 2.0 for o, w in zip(offsets, widths)])
    across = [r + (np.arange(k) + 0.5) * (w / k) for r, w in zip(right, widths)
              for k in [max(1, int(math.ceil(w / step_m)))]]
    counts = np.array([len(a) for a in across])
    return left, right, np.concatenate(across), counts, np.concatenate([[0], np.cumsum(
        counts)[:-1]])


class SectionControl:
    """Automatic section control of a boom ``layout`` over ``coverage`` (a
    :class:`~sprayer_control.rate.coverage.CoverageMap`, which holds the boundary).

    overlap_pct [%], open_latency_s / close_latency_s [s], period_s: the control period [s];
    min_speed_kmh: below it the commands hold. Every section starts closed.
    """

    def __init__(self, layout, coverage, overlap_pct=OVERLAP_PCT, open_latency_s=0.3,
                 close_latency_s=0.3, period_s=0.1, min_speed_kmh=1.0):
        self.layout = layout
        self.coverage = coverage
        self.overlap_pct = float(overlap_pct)
        self.period_s = float(period_s)
        self.min_speed_m_s = float(min_speed_kmh) / 3.6
        n = layout.count
        self.commanded = (False,) * n
        self.valves = ValveModel(self.commanded, open_latency_s, close_latency_s)
        #: The look-ahead of an opening (True) and a closing (False) switch [s]: the valves'
        #: latencies (the valve model's are the same; a test may make them differ).
        self.lookahead_s = dict(self.valves.latency)
        self.overrides = ['auto'] * n
        # Sample points across each section: centres of sub-stretches at most half a cell.
        self._left, self._right, self._across_all, self._counts, self._starts = \
            section_samples(layout, coverage.grid.resolution_m / 2.0)
        self._last = None
        #: The turn rate at the last step [rad/s] (from the last two poses).
        self.turn_rad_s = 0.0
        #: The guidance line (:class:`~sprayer_control.rate.guidance.GuidancePath`), or
        #: None: the strips ahead are read on it while the vehicle is on it.
        self.guidance = None
        #: The path ahead the last step read its strips on (a ``future``, see
        #: :meth:`bad_fraction`), or None (the arc of the turn rate).
        self.future = None

    @property
    def actual(self):
        """The section states that hold now (after the latencies)."""
        return self.valves.actual

    def set_latencies(self, open_latency_s, close_latency_s):
        """The valves' opening and closing latencies [s], looked ahead by."""
        self.valves.latency = {True: float(open_latency_s), False: float(close_latency_s)}
        self.lookahead_s = dict(self.valves.latency)

    def set_override(self, section, mode):
        """``mode`` ('on', 'off', 'auto') for ``section`` (0-based index, or None: every
        section)."""
        if mode not in MODES:
            raise ValueError(f'override mode must be one of {MODES}, got {mode!r}')
        if section is None:
            self.overrides = [mode] * self.layout.count
        elif 0 <= section < self.layout.count:
            self.overrides[section] = mode
        else:
            raise ValueError(f'no section {section + 1} on a boom of {self.layout.count}')

    def break_track(self):
        """Forget the last pose: the next step paints nothing behind it (a pose lost, a
        jump)."""
        self._last = None

    # --- the rule --------------------------------------------------------------------------

    def bad_fraction(self, x_m, y_m, heading_rad, speed_m_s, ahead_s, yaw_rate_rad_s=0.0,
                     future=None):
        """The smallest share, over the stations of the strip ahead (from ``ahead_s`` for
        one control period), of each section's width over sprayed area or outside the
        boundary; shape (sections,), or (len(ahead_s), sections) for a sequence of
        ``ahead_s`` [s]. The boom moves on at ``speed_m_s`` turning at ``yaw_rate_rad_s``
        (an arc; 0: straight on), or where ``future`` (a callable: times ahead [s], array ->
        the boom centre's x, y [m] and heading [rad] then, arrays) says, so on a turn each
        section's strip is where its own nozzles go (the inner end's behind it on a tight
        one); a point that moves less than a cell is looked at a cell ahead (never the cells
        it just painted)."""
        g = self.coverage.grid
        aheads = np.atleast_1d(np.asarray(ahead_s, dtype=float))
        length = speed_m_s * self.period_s
        k = max(2, int(math.ceil(length / (g.resolution_m / 2.0))) + 1)
        taus = (aheads[:, None] + np.linspace(0.0, self.period_s, k)[None, :]).reshape(-1)
        cx, cy, ch = (_arc(x_m, y_m, heading_rad, speed_m_s, yaw_rate_rad_s, taus)
                      if future is None else (np.asarray(a, dtype=float)
                                              for a in future(taus)))
        b = self._across_all[None, :]
        px = cx[:, None] - b * np.sin(ch)[:, None]
        py = cy[:, None] + b * np.cos(ch)[:, None]
        # Where each point is now, and how far it will have moved.
        qx, qy = x_m - b * math.sin(heading_rad), y_m + b * math.cos(heading_rad)
        dx, dy = px - qx, py - qy
        dist = np.hypot(dx, dy)
        near = dist < g.resolution_m
        if np.any(near):
            c, s = math.cos(heading_rad), math.sin(heading_rad)
            with np.errstate(divide='ignore', invalid='ignore'):
                ux = np.where(dist > 1e-9, dx / dist, c)
                uy = np.where(dist > 1e-9, dy / dist, s)
            px = np.where(near, qx + g.resolution_m * ux, px)
            py = np.where(near, qy + g.resolution_m * uy, py)
        bad = self.coverage.sprayed_or_outside(px, py)
        shares = np.add.reduceat(bad, self._starts, axis=1) / self._counts
        out = shares.reshape(len(aheads), k, -1).min(axis=1)
        return out if np.ndim(ahead_s) else out[0]

    def yaw_rate(self, t_s, heading_rad):
        """The turn rate from the last pose to a heading at ``t_s`` [rad/s] (0 without one)."""
        if self._last is None or t_s <= self._last[0]:
            return 0.0
        return math.remainder(heading_rad - self._last[1][2], math.tau) / (t_s - self._last[0])

    def strips_ahead_s(self):
        """Where the rule's strips start, {True: an opening's, False: a closing's} [s ahead]:
        the look-ahead less and plus half a control period (the module's rule), an opening's
        not behind the boom."""
        half = self.period_s / 2.0
        return {True: max(0.0, self.lookahead_s[True] - half),
                False: self.lookahead_s[False] + half}

    def _within(self, target):
        """The later control instants a switch to ``target`` commanded now is still pending
        at: 1 .. this (its latency over the period, rounded up, less one)."""
        return max(0, int(math.ceil(self.valves.latency[bool(target)] / self.period_s
                                    - 1e-9)) - 1)

    def _horizon(self):
        return max(self._within(True), self._within(False))

    def rule(self, x_m, y_m, heading_rad, speed_m_s, steps, yaw_rate_rad_s=0.0, future=None):
        """(close, stay_closed), bool arrays of shape (steps, sections): at this pose and
        at each of the next control instants on the way (straight on, on the arc of
        ``yaw_rate_rad_s`` or on the ``future`` path), whether the rule closes an open
        section and keeps a closed one closed (the module's rule, its strips from
        :meth:`strips_ahead_s`)."""
        lat = self.strips_ahead_s()
        thr = self.overlap_pct / 100.0
        pose = (x_m, y_m, heading_rad, speed_m_s)
        j = self.period_s * np.arange(steps)
        apart = (lat[False] - lat[True]) / self.period_s
        m = int(round(apart))
        if abs(apart - m) < 1e-9:
            # The two strips a whole number of periods apart (equal latencies: the half
            # period each way puts them one apart): one set of strips, each read once.
            first = min(lat[True], lat[False])
            bad = self.bad_fraction(*pose, first + self.period_s * np.arange(steps + abs(m)),
                                    yaw_rate_rad_s, future) > thr
            close_from, open_from = (m, 0) if m >= 0 else (0, -m)
            bad_close = bad[close_from:close_from + steps]
            bad_open = bad[open_from:open_from + steps]
        else:
            both = self.bad_fraction(*pose, np.concatenate((lat[False] + j, lat[True] + j)),
                                     yaw_rate_rad_s, future) > thr
            bad_close, bad_open = both[:steps], both[steps:]
        close = bad_close & (bad_open if lat[True] > lat[False] else True)
        stay_closed = bad_open | (bad_close if lat[False] > lat[True] else False)
        return close, stay_closed

    def _choices(self, close, stay_closed, rows):
        """(keep_open, reopen), bool arrays of shape (rows, sections), from the rule's
        ``close`` and ``stay_closed`` (row r an instant, the rows after it the instants
        after): at each of the first ``rows`` instants whether an open section stays open
        (unless the rule closes it then and keeps it closed at every instant its closing is
        still pending at, :meth:`_within`) and a closed one opens (unless the rule keeps it
        closed then or closes it at any instant its opening is still pending at): a switch
        the rule would take back before its valve has made it is not commanded (the valve
        would not make it)."""
        r = np.arange(rows)

        def later(a, w):
            # At each instant r, how many of the w instants after it are True.
            c = np.concatenate((np.zeros((1, a.shape[1]), dtype=int), np.cumsum(a, axis=0)))
            return c[r + 1 + w] - c[r + 1]
        n_close, n_open = self._within(False), self._within(True)
        keep_open = ~(close[:rows] & (later(stay_closed, n_close) == n_close))
        reopen = ~stay_closed[:rows] & (later(close, n_open) == 0)
        return keep_open, reopen

    @staticmethod
    def _choose(keep_open, reopen, commanded, pending):
        """The automatic states at an instant from its row of :meth:`_choices` (lists of
        bool): a section with a switch ``pending`` keeps its command (the dwell)."""
        return tuple(bool(on) if waits else (k if on else o)
                     for on, waits, k, o in zip(commanded, pending, keep_open, reopen))

    def decide(self, x_m, y_m, heading_rad, speed_m_s, commanded=None, yaw_rate_rad_s=0.0,
               future=None, pending=None):
        """The states to command at this pose [m, m, rad] and speed [m/s], turning at
        ``yaw_rate_rad_s`` or on the ``future`` path (:meth:`bad_fraction`) (``commanded``:
        the states commanded before, default this control's; ``pending``: per section, True
        while its last switch has not taken effect, default the valve model's)."""
        commanded = self.commanded if commanded is None else commanded
        if pending is None:
            pending = tuple(p is not None for p in self.valves.pending)
        if speed_m_s < self.min_speed_m_s:
            auto = commanded
        else:
            close, stay_closed = self.rule(x_m, y_m, heading_rad, speed_m_s,
                                           self._horizon() + 1, yaw_rate_rad_s, future)
            keep_open, reopen = self._choices(close, stay_closed, 1)
            auto = self._choose(keep_open[0].tolist(), reopen[0].tolist(), commanded, pending)
        return tuple(a if m == 'auto' else m == 'on' for a, m in zip(auto, self.overrides))

    # --- the control instant -------------------------------------------------------------

    def _paint(self, t0, p0, t1, p1, states):
        if not any(states) or t1 <= t0:
            return
        on = np.array(states)
        self.coverage.sweep(p0[0], p0[1], p1[0], p1[1], p0[2], self._left[on], self._right[on],
                            p1[2])

    def advance(self, t_s, x_m, y_m, heading_rad):
        """Paint the coverage from the last pose to this one with the states that held,
        splitting the interval at each valve switch."""
        last, self._last = self._last, (float(t_s), (float(x_m), float(y_m),
                                                     float(heading_rad)))
        if last is None:
            self.valves.switch(t_s)
            return
        t0, p0 = last
        p1 = self._last[1]
        while True:
            due = self.valves.next_due(t_s)
            t_cut = t_s if due is None else max(due, t0)
            frac = 1.0 if t_s <= t0 else (t_cut - t0) / (t_s - t0)
            turn = math.remainder(p1[2] - p0[2], math.tau)
            p_cut = (p0[0] + frac * (p1[0] - p0[0]), p0[1] + frac * (p1[1] - p0[1]),
                     p0[2] + frac * turn)
            self._paint(t0, p0, t_cut, p_cut, self.valves.actual)
            t0, p0 = t_cut, p_cut
            if due is None:
                break
            self.valves.switch(due)

    def step(self, t_s, x_m, y_m, heading_rad, speed_m_s, future=None):
        """One control instant at ``t_s`` [s] at the boom centre (x, y) [m], heading [rad],
        speed [m/s]: the coverage is brought up to here, then the commands are decided
        and issued: on the ``future`` path (:meth:`bad_fraction`: the ideal's foresight)
        when given, else on the :attr:`guidance` line from the vehicle's projection onto
        it while it is on it, else on the arc of the turn rate since the last pose.
        Returns the commanded states."""
        self.turn_rad_s = self.yaw_rate(t_s, heading_rad)
        self.advance(t_s, x_m, y_m, heading_rad)
        if future is None and self.guidance is not None:
            future = self.guidance.future(x_m, y_m, heading_rad, speed_m_s)
        self.future = future
        self.commanded = self.decide(x_m, y_m, heading_rad, speed_m_s,
                                     yaw_rate_rad_s=self.turn_rad_s, future=future)
        self.valves.command(self.commanded, t_s)
        return self.commanded

    def hold(self, t_s):
        """A control instant without a pose: the automatic sections hold their commands (the
        operator's overrides still apply) and nothing is painted. Returns the commanded
        states."""
        self.break_track()
        self.future = None
        self.valves.switch(t_s)
        self.commanded = tuple(c if m == 'auto' else m == 'on'
                               for c, m in zip(self.commanded, self.overrides))
        self.valves.command(self.commanded, t_s)
        return self.commanded

    def plan(self, t_s, x_m, y_m, heading_rad, speed_m_s, horizon_s):
        """The commands ahead as the rate loop's preview reads them: a :class:`SwitchPlan`
        from ``t_s`` with the states commanded now and each later change of the commands,
        at the control instant it will be issued (it takes effect a valve latency later),
        over ``horizon_s`` [s]: those the look-ahead will issue at this speed on the path
        the last step read its strips on (:attr:`future`) or else on the arc of its turn
        rate, the coverage as it is now. Nothing changes here."""
        commanded = self.commanded
        switches = []
        n = int(math.floor(horizon_s / self.period_s + 1e-9))
        w = self.turn_rad_s
        path = self.future
        if path is None:
            xs, ys, hs = _arc(x_m, y_m, heading_rad, speed_m_s, w,
                              self.period_s * np.arange(1, n + 1))
            ahead = None
        else:
            xs, ys, hs = (np.asarray(a, dtype=float) for a in path(self.period_s
                                                                   * np.arange(1, n + 1)))
            ahead = (lambda taus: path(self.period_s + np.asarray(taus, dtype=float)))
        # When each section's pending switch takes effect (the dwell, as in step).
        due = [None if p is None else p[1] for p in self.valves.pending]
        # The rule along the arc once: the instants 1..n and those a switch looks past them
        # (on the arc each instant's strips are the first one's moved on).
        moving = speed_m_s >= self.min_speed_m_s
        if moving and n:
            close, stay_closed = self.rule(xs[0], ys[0], hs[0], speed_m_s,
                                           n + self._horizon(), w, ahead)
            keep_open, reopen = (a.tolist() for a in self._choices(close, stay_closed, n))
        for j in range(1, n + 1):
            t = t_s + j * self.period_s
            # The valves' switches due by then have taken effect before the step decides.
            pending = tuple(d is not None and d > t + 1e-12 for d in due)
            auto = (self._choose(keep_open[j - 1], reopen[j - 1], commanded, pending)
                    if moving else commanded)
            states = tuple(a if m == 'auto' else m == 'on'
                           for a, m in zip(auto, self.overrides))
            if states != commanded:
                switches.append((t, states))
                for i, (a, b) in enumerate(zip(commanded, states)):
                    if a != b:
                        due[i] = t + self.valves.latency[b]
            commanded = states
        return SwitchPlan(t_s, self.commanded, switches)


class SwitchPlan:
    """The planned section commands as the rate loop's ``plan`` (:class:`~sprayer_control.
    rate.supervisor.RateSupervisor`): ``switches`` [(time_s, states)] from ``t0_s`` [s] with
    the ``states`` commanded then, each at the instant it is commanded (the valves follow a
    latency later: the supervisor's feedforward shifts by ``section_latency_s``); unknown
    (None) once it is older than ``stale_s``."""

    #: Its times are the instants the commands go out (the section control's own).
    command_instants = True

    def __init__(self, t0_s, states, switches, stale_s=1.0):
        self.t0_s, self.states = float(t0_s), tuple(states)
        self.switches = sorted((float(t), tuple(s)) for t, s in switches)
        self.stale_s = float(stale_s)

    def speeds_kmh(self, times_s):
        """Not known here: None."""
        return None

    def sections(self, times_s):
        """The states at each of ``times_s`` [s]; None when the plan is stale."""
        times = np.asarray(times_s, dtype=float)
        if times.size == 0 or times[0] - self.t0_s > self.stale_s:
            return None
        out = []
        for t in times:
            states = self.states
            for ts, st in self.switches:
                if ts <= t + 1e-12:
                    states = st
                else:
                    break
            out.append(states)
        return out


@dataclass(slots=True)
class SectionStep:
    """One control instant: t_ns [ns]; states commanded; actual: the states that hold
    (modelled); held: True when the pose was not known and the commands held; plan: the
    commands ahead (:class:`SwitchPlan`; with the pose lost, the commands held)."""

    t_ns: int
    states: tuple
    actual: tuple
    held: bool
    plan: list


class SectionSupervisor(Reconfigurable):
    """The node's policy around :class:`SectionControl`: ``config`` by
    :data:`SECTION_CONTROL_PARAMS` name; the pose and speed conditioned like the rate loop's
    (frames, NaN, jumps, staleness); a stale pose holds the commands and WARNs; the coverage
    restored from and saved to ``coverage_file``."""

    def __init__(self, config=None, start_ns=0):
        config = self.prepare(config or {})
        self._config = config
        layout = layout_from_config(config)
        boundary = boundary_from_geojson(config['boundary_file'])
        coverage = CoverageMap.for_boundary(boundary, config['coverage_resolution_m'],
                                            layout.width_m)
        path = config['coverage_file']
        self.restored = bool(path) and os.path.exists(path)
        if self.restored:
            coverage.restore(path)
        self.controller = SectionControl(
            layout, coverage, config['overlap_pct'], config['section_open_latency_s'],
            config['section_close_latency_s'], config['sample_time_s'], config['min_speed_kmh'])
        self.poses = Conditioner(pose_rules(config))
        self.speed = Conditioner(speed_rules(config))
        self._saved_ns = int(start_ns)
        self._start_ns = int(start_ns)
        self._window = {}
        self.last = None

    @property
    def config(self):
        return dict(self._config)

    @staticmethod
    def prepare(config):
        """The merged config; ValueError when it cannot run (no boundary file)."""
        config = merged(SECTION_CONTROL_PARAMS, dict(config))
        if not config['boundary_file']:
            raise ValueError('boundary_file is empty: section control needs the field '
                             'boundary (a GeoJSON Polygon in the map frame)')
        return config

    def apply(self, config):
        for name in ('section_nozzles', 'nozzle_spacing_m', 'boundary_file', 'coverage_file',
                     'coverage_resolution_m'):
            if config[name] != self._config[name]:
                raise ValueError(f'{name} is set at start-up only')
        c = self.controller
        c.overlap_pct, c.period_s = config['overlap_pct'], config['sample_time_s']
        c.min_speed_m_s = config['min_speed_kmh'] / 3.6
        c.set_latencies(config['section_open_latency_s'], config['section_close_latency_s'])
        if c.guidance is not None:
            c.guidance.tolerance_m = config['guidance_tolerance_m']
        self.poses.reconfigure(pose_rules(config))
        self.speed.reconfigure(speed_rules(config))
        self._config = config

    def on_odometry(self, now_ns, stamp_ns, x_m, y_m, heading_rad, speed_m_s, frame_id=None,
                    child_frame_id=None):
        """The vehicle's pose [m, m, rad] and forward speed [m/s]; returns the (pose, speed)
        refusal reasons (None when kept)."""
        c = self._config
        source = (c['map_frame_id'] if frame_id is None else frame_id,
                  c['vehicle_frame_id'] if child_frame_id is None else child_frame_id)
        return (self.poses.offer(now_ns, stamp_ns, (float(x_m), float(y_m),
                                                    float(heading_rad)), source),
                self.speed.offer(now_ns, stamp_ns, speed_m_s, source[1]))

    def on_guidance(self, frame_id, points_xy):
        """The guidance line: ``points_xy`` [(x, y)] [m] in ``frame_id``, which must be
        ``map_frame_id``; an empty path removes it (the arc of the turn rate again). Returns
        None when taken, else the reason it is refused."""
        if not len(points_xy):
            self.controller.guidance = None
            return None
        if frame_id != self._config['map_frame_id']:
            return (f'guidance in frame {frame_id!r}, not the field\'s '
                    f'{self._config["map_frame_id"]!r}')
        try:
            self.controller.guidance = GuidancePath(points_xy,
                                                    self._config['guidance_tolerance_m'])
        except ValueError as exc:
            return str(exc)
        return None

    def on_override(self, overrides):
        """{section index (0-based) or None for all: 'on' / 'off' / 'auto'}; 'all' first."""
        for section in sorted(overrides, key=lambda k: -1 if k is None else k):
            self.controller.set_override(section, overrides[section])

    def control(self, t_ns):
        """One control instant: the :class:`SectionStep`."""
        c, core = self._config, self.controller
        pose, speed = self.poses.latest(t_ns), self.speed.latest(t_ns)
        t_s = t_ns * 1e-9
        if pose is None or speed is None:
            core.hold(t_s)
            held, plan = True, SwitchPlan(t_s, core.commanded, [])
            self._window['held'] = self._window.get('held', 0) + 1
        else:
            held = False
            v = max(float(speed.value), 0.0)
            x, y, heading = pose_at(pose.value, (t_ns - pose.stamp_ns) * 1e-9, v, 0.0)
            core.step(t_s, x, y, heading, v)
            plan = core.plan(t_s, x, y, heading, v, c['plan_horizon_s'])
        if c['coverage_file'] and t_ns - self._saved_ns >= c['coverage_save_period_s'] * 1e9:
            self.save()
            self._saved_ns = t_ns
        self.last = SectionStep(t_ns, core.commanded, core.actual, held, plan)
        return self.last

    def save(self):
        """Write the coverage map to ``coverage_file`` (if set)."""
        if self._config['coverage_file']:
            self.controller.coverage.save(self._config['coverage_file'])

    def release(self):
        """Stopping: the coverage is saved."""
        self.save()

    def health(self, t_ns):
        w, self._window = self._window, {}
        core = self.controller
        summary = core.coverage.summary()
        manual = [f'{i + 1}:{m}' for i, m in enumerate(core.overrides) if m != 'auto']
        if w.get('held') and t_ns - self._start_ns > self._config['pose_timeout_s'] * 1e9:
            level, message = WARN, 'vehicle pose lost: sections held'
        elif manual:
            level, message = OK, 'manual override on section ' + ', '.join(manual)
        else:
            level, message = OK, (f'automatic: {sum(core.commanded)} of '
                                  f'{len(core.commanded)} sections open')
        values = {'commanded': ''.join('1' if s else '0' for s in core.commanded),
                  'actual': ''.join('1' if s else '0' for s in core.actual),
                  'overrides': ','.join(core.overrides), 'held_steps': w.get('held', 0),
                  'coverage_restored': self.restored,
                  'guidance': ('none' if core.guidance is None else
                               'held: no pose' if self.last is not None and self.last.held
                               else 'on the path' if core.future is not None else
                               'off the path'),
                  'field_ha': summary['field_m2'] / 1e4,
                  'sprayed_ha': summary['sprayed_m2'] / 1e4,
                  'skip_pct': summary['skip_pct'], 'overlap_pct': summary['overlap_pct']}
        values.update(self.poses.counts('rejected_pose_'))
        values.update(self.speed.counts('rejected_speed_'))
        return Health(level, message, values)
