"""The ideal of a field pass: what a controller limited only by the valve's travel rate would
land, so every controller's figures are read against the physical limit (docs/field-pass.md).

Two oracle "controllers" drive the real plant (:class:`~sprayer_sim.plants.sprayer.
SprayerPlant`, with its section latency, motor lag, stops and flow split) through the same
loop, booking and scoring as every controller (:func:`~sprayer_sim.loops.rate_loop.
drive_pass`); they read no meter, so the flowmeter's lag, delay and noise do not touch them.

* **The target position** x*: where the plant's exact static map (:func:`~sprayer_sim.
  plants.sprayer.flow_split`, :func:`~sprayer_sim.plants.sprayer.operating_position`) has
  the open nozzles pass the need (:class:`~sprayer_sim.loops.rate_loop.PassNeed`: the rate
  under the open width times the speed and the open width), clipped to the valve's reach.
* **ideal** (causal): at each control instant t_k, x* of the need at t_k with the sections
  actually open (with none open, the commanded ones; with none commanded, the valve holds).
* **ideal_preview** (the known future): the whole pass is known, so the valve's path is
  planned: the positions p_k at the instants that minimise ``Σ_k w_k |p_k - x*_k|`` with
  ``|p_k - p_(k-1)| <= Ts / full_travel_s`` (a linear program), x*_k the position for the
  need of the interval ending at t_k (its middle, the sections open at t_k) and ``w_k =
  (dQ/dx)_k / R_k`` (the static map's slope over the rate there), so that the sum is, to
  first order, the area-weighted relative dose error (∫|Q - Q*| dt / R is proportional to
  it). For a step in the need it starts moving half the travel's time early and arrives
  half of it late: the dose error of the step is half the causal ideal's.
* **The drive** (:class:`PlungerDrive`): the duty that puts the plunger on the target angle
  at the next instant, exact for the motor's first-order lag, within ±100 %: the valve moves
  at its full speed until it is there.
"""

import math

import numpy as np
from scipy import optimize, sparse

from sprayer_sim.loops.rate_loop import drive_pass, recovery_table, start_plant
from sprayer_sim.plants.sprayer import flow_split, operating_position

#: Half-width of the difference that gives the static map's slope dQ/dx [valve position].
SLOPE_STEP = 1e-4


class PlungerDrive:
    """The duty [%] that brings the plunger of ``spec``'s valve to a target angle at the
    next control instant: the motor's speed follows ``τ ω' = Dv/100 ω_max - ω``, so over one
    sample at a held duty the angle moves ``w Ts + (ω0 - w) τ (1 - e^(-Ts/τ))``, w the
    commanded speed; solved for w, clipped to ±ω_max, and given as the duty the drive turns
    into w (beyond its dead zone). The motor's speed is tracked from the duties given (0 at a
    stop, where the plunger stands)."""

    def __init__(self, spec):
        self.spec = spec
        ts, tau = spec.sample_time_s, spec.valve_motor_lag_s
        self._lag = tau * (1.0 - math.exp(-ts / tau)) if tau > 0.0 else 0.0
        self._decay = math.exp(-ts / tau) if tau > 0.0 else 0.0
        self.omega = 0.0

    def duty(self, theta_rad, target_rad):
        """The duty [%] from ``theta_rad`` (the plunger's angle now) toward ``target_rad``."""
        spec = self.spec
        travel, w_max = spec.valve_travel_rad, spec.valve_max_speed_rad_s
        if theta_rad <= 0.0 or theta_rad >= travel:
            self.omega = 0.0
        target = min(max(target_rad, 0.0), travel)
        w = (target - theta_rad - self.omega * self._lag) / (spec.sample_time_s - self._lag)
        w = min(max(w, -w_max), w_max)
        self.omega = w + (self.omega - w) * self._decay
        if w == 0.0:
            return 0.0
        # The drive's inverse: beyond its dead zone d the speed is ω_max (|Dv| - d) / (100 - d).
        dead = spec.valve_dead_zone_pct
        return math.copysign(dead + abs(w) / w_max * (100.0 - dead), w)


def position_for(spec, nozzle_flow_lpm, states):
    """The valve position (0-1) where the nozzles open in ``states`` pass
    ``nozzle_flow_lpm`` [l/min], clipped to the valve's reach (0 below it, 1 above)."""
    if nozzle_flow_lpm <= flow_split(spec, 0.0, states).nozzle_flow_lpm:
        return 0.0
    if nozzle_flow_lpm >= flow_split(spec, 1.0, states).nozzle_flow_lpm:
        return 1.0
    return operating_position(spec, nozzle_flow_lpm, states)


def map_slope(spec, x, states):
    """dQ_nozzles/dx of the static map at position ``x`` with ``states`` [l/min per unit of
    travel] (a central difference, one-sided at the stops)."""
    lo, hi = max(0.0, x - SLOPE_STEP), min(1.0, x + SLOPE_STEP)
    return ((flow_split(spec, hi, states).nozzle_flow_lpm
             - flow_split(spec, lo, states).nozzle_flow_lpm) / (hi - lo))


def planned_path(x_star, weights, p0, step):
    """The valve path of the known future: positions p_1..p_n (shape (n,)) minimising
    ``Σ weights_k |p_k - x_star_k|`` with ``|p_k - p_(k-1)| <= step``, p_0 = ``p0`` and
    p_1 = p0 (the first sample's duty is 0), 0 <= p <= 1; a linear program (HiGHS).
    Returns (path, the objective)."""
    x = np.asarray(x_star, dtype=float)
    w = np.asarray(weights, dtype=float)
    n = x.size
    eye = sparse.identity(n, format='csr')
    diff = sparse.diags([np.ones(n - 1), -np.ones(n - 1)], [1, 0], shape=(n - 1, n))
    zero = sparse.csr_matrix((n - 1, n))
    a_ub = sparse.vstack([sparse.hstack([eye, -eye]), sparse.hstack([-eye, -eye]),
                          sparse.hstack([diff, zero]), sparse.hstack([-diff, zero])],
                         format='csr')
    b_ub = np.concatenate([x, -x, np.full(2 * (n - 1), step)])
    bounds = [(p0, p0)] + [(0.0, 1.0)] * (n - 1) + [(0.0, None)] * n
    res = optimize.linprog(np.concatenate([np.zeros(n), w]), A_ub=a_ub, b_ub=b_ub,
                           bounds=bounds, method='highs')
    if res.status != 0:
        raise RuntimeError(f'the ideal path\'s linear program failed: {res.message}')
    return res.x[:n], float(res.fun)


def raw_targets(spec, need, instants, states):
    """(x*_k, w_k) at the control ``instants`` k (t_k = k Ts, an array) with the section
    ``states`` actually open then (a list): the position for the need of the interval
    ending at t_k (its middle) and the static map's slope there over the rate; NaN and 0
    where no section is open or there is nothing to lay."""
    ts = spec.sample_time_s
    t_mid = ts * (np.asarray(instants, dtype=float) - 0.5)
    flows = need.flows_lpm(t_mid, states)
    rates = need.rates_lha(t_mid, states)
    x = np.full(len(states), np.nan)
    w = np.zeros(len(states))
    for k, (q, r, s) in enumerate(zip(flows, rates, states)):
        if any(s) and r > 0.0:
            x[k] = position_for(spec, q, s)
            w[k] = map_slope(spec, x[k], s) / r
    return x, w


def filled_targets(x, w):
    """``x``, ``w`` of :func:`raw_targets` with the instants that lay nothing costing
    nothing (a weight 1e-9 of the largest, the target the next one that counts, after the
    last the last, so the path rests there); None when none counts."""
    counted = np.flatnonzero(np.isfinite(x))
    if not counted.size:
        return None
    nxt = np.minimum(np.searchsorted(counted, np.arange(x.size)), counted.size - 1)
    return np.where(np.isfinite(x), x, x[counted[nxt]]), np.maximum(w, 1e-9 * w.max())


def preview_targets(spec, need, states):
    """(x*_k, w_k) of :func:`planned_path` for the pass: ``states`` the sections actually
    open at each instant t_k = k Ts, k = 1..n (a list); :func:`filled_targets` of
    :func:`raw_targets` (none counting: 0 everywhere at weight 1)."""
    filled = filled_targets(*raw_targets(spec, need, np.arange(1, len(states) + 1), states))
    return filled if filled is not None else (np.zeros(len(states)), np.ones(len(states)))


def horizon_pass(spec, fp, need, n, rate_lha, initial_speed_kmh, sections, states,
                 known=None, horizon=None, name='ideal_horizon'):
    """The ideal that knows the future over a horizon, re-planned at every instant: at t_k
    the valve's path over the next ``horizon`` instants (default its full travel's time and
    one) by :func:`planned_path` from where it stands, the first step driven. It knows the
    speeds and the prescription over the horizon and the section states ``states`` (the
    plant's at each instant 1..n, shape (n, sections), as ``sections`` commands them) only
    ``known`` instants ahead, held beyond (None: the whole horizon, every planned switch
    known). With ``known`` the instants a command takes to reach the valves it knows what
    a rate loop without the planned switches knows (each switch from its command); with
    None, what the planned switches add. Returns the
    :class:`~sprayer_sim.loops.rate_loop.PassResult`."""
    travel, ts = spec.valve_travel_rad, spec.sample_time_s
    step = ts / spec.valve_full_travel_s
    if horizon is None:
        horizon = int(math.ceil(spec.valve_full_travel_s / ts)) + 1
    states = [tuple(bool(v) for v in s) for s in states]
    truth = raw_targets(spec, need, np.arange(1, n + 1), states)
    cache = {}

    def targets(k):
        """x*, w at the instants k..k+horizon (clipped to n) as known at t_k."""
        j = np.arange(k, min(k + horizon, n) + 1)
        x, w = truth[0][j - 1].copy(), truth[1][j - 1].copy()
        if known is not None:
            held = states[min(k + known, n) - 1]
            later = [i for i, jj in enumerate(j) if jj > k + known and states[jj - 1] != held]
            missing = [int(j[i]) for i in later if (int(j[i]), held) not in cache]
            if missing:
                xs, ws = raw_targets(spec, need, missing, [held] * len(missing))
                cache.update({(jj, held): (xv, wv) for jj, xv, wv in zip(missing, xs, ws)})
            for i in later:
                x[i], w[i] = cache[(int(j[i]), held)]
        return filled_targets(x, w)

    plant = start_plant(spec, fp, rate_lha, initial_speed_kmh)
    drive = PlungerDrive(spec)

    def control(t_ns, commanded, sample):
        k = int(round(t_ns * 1e-9 / ts))
        theta = sample.valve_angle_rad
        ahead = targets(k) if k < n else None
        if ahead is None:
            return drive.duty(theta, theta), None
        x, w = ahead
        p = theta / travel
        if np.ptp(x) < 1e-12:
            target = x[0]            # one target over the horizon: straight there
        else:
            target = planned_path(x, w, p, step)[0][1]
        return drive.duty(theta, target * travel), None

    result = drive_pass(spec, fp, plant, need, control, n, name, sections)
    result.recovery = recovery_table(result.trace, fp.events)
    return result


def ideal_passes(spec, fp, need, n, rate_lha, initial_speed_kmh, sections=None):
    """The ideal's two passes of ``fp`` over ``n`` control instants from the start of
    :func:`~sprayer_sim.loops.rate_loop.start_plant`: {'ideal': causal, 'ideal_preview':
    the known future}, each a :class:`~sprayer_sim.loops.rate_loop.PassResult` with its
    recovery table (figures left to the caller). ``sections(t_s)``: the section commands
    at each instant, as :func:`~sprayer_sim.loops.rate_loop.drive_pass` takes them (None:
    the pass's own schedule, led by the latencies); a whole field replays the commands its
    section control issued."""
    travel = spec.valve_travel_rad

    plant = start_plant(spec, fp, rate_lha, initial_speed_kmh)
    drive = PlungerDrive(spec)

    def causal(t_ns, commanded, sample):
        states = sample.section_states if any(sample.section_states) else commanded
        theta = sample.valve_angle_rad
        if not any(states):
            return drive.duty(theta, theta), None
        q = float(need.flows_lpm([t_ns * 1e-9], [states])[0])
        return drive.duty(theta, position_for(spec, q, states) * travel), q

    first = drive_pass(spec, fp, plant, need, causal, n, 'ideal', sections)
    x_star, weights = preview_targets(spec, need, [tuple(s) for s in first.section_states])
    plant = start_plant(spec, fp, rate_lha, initial_speed_kmh)
    path, _ = planned_path(x_star, weights, plant.valve_position,
                           spec.sample_time_s / spec.valve_full_travel_s)
    drive = PlungerDrive(spec)
    setpoints = need.flows_lpm(spec.sample_time_s * np.arange(1, n + 1),
                               [tuple(s) for s in first.section_states])

    def preview(t_ns, commanded, sample):
        k = int(round(t_ns * 1e-9 / spec.sample_time_s))      # instant k of 1..n
        target = path[min(k, n - 1)] * travel                  # p_(k+1), 0-based
        return drive.duty(sample.valve_angle_rad, target), float(setpoints[k - 1])

    second = drive_pass(spec, fp, plant, need, preview, n, 'ideal_preview', sections)
    for r in (first, second):
        r.recovery = recovery_table(r.trace, fp.events)
    return {'ideal': first, 'ideal_preview': second}
