"""The flow loop simulated without ROS, with exactly the timing of the node graph.

In the graph every node acting at t_k uses the latest input stamped strictly before t_k
(see ``msg_defs``). So at t_k = k Ts:

* the plant advances with the duty commanded at t_(k-1) and publishes flow(k);
* the controller computes duty(k) from setpoint(t_k) and the measurement of t_(k-1).

At t_1 the controller has no measurement yet and holds its initial duty.
:func:`simulate_flow_loop` runs that schedule in a plain loop; the graph test checks the
node graph reproduces it sample for sample.
"""

from dataclasses import dataclass, field

import numpy as np

from sprayer_control.flow.supervisor import FlowSupervisor
from sprayer_sim.scenarios.schedule import to_ns


@dataclass
class FlowTrace:
    """Samples of one run at the control instants t_k, each array of shape (n,).

    t_s [s]; setpoint_lpm, flow_lpm (true), measured_lpm [l/min]; duty_pct [%] commanded at
    t_k; mode (str); iterations, status (solver); saturated (bool); violation [%] before
    clipping; compute_s: wall time of the controller step [s].
    """

    t_s: np.ndarray
    setpoint_lpm: np.ndarray
    flow_lpm: np.ndarray
    measured_lpm: np.ndarray
    duty_pct: np.ndarray
    mode: list = field(default_factory=list)
    iterations: np.ndarray = None
    status: list = field(default_factory=list)
    saturated: np.ndarray = None
    violation: np.ndarray = None
    compute_s: np.ndarray = None


def simulate_flow_loop(controller, plant, meter, setpoint_lpm, duration_s, changes=None):
    """Run ``controller`` (a FlowController, or the FlowSupervisor the node runs) on
    ``plant`` (FlowPlant) through ``meter`` (Flowmeter) for ``duration_s`` against the
    ``setpoint_lpm`` Schedule; return FlowTrace. Every reading and setpoint goes through
    the supervisor's conditioning, as in the node.

    changes: optional {t_s: {parameter: value}}: each is applied with ``reconfigure`` just
    before the first control instant at or after t_s, as a parameter update reaches the
    node between two control steps.
    """
    sup = controller if isinstance(controller, FlowSupervisor) else \
        FlowSupervisor(controller=controller)
    ts_ns = to_ns(plant.sample_time_s)
    n = int(to_ns(duration_s) // ts_ns)
    pending = sorted((to_ns(t), c) for t, c in (changes or {}).items())
    rows = []
    duty = sup.controller.duty_pct
    for k in range(1, n + 1):
        t_ns = k * ts_ns
        while pending and pending[0][0] <= t_ns:
            sup.reconfigure(pending.pop(0)[1])
        flow = plant.step(duty)
        meas = meter.measure(flow).flow_lpm
        sup.on_setpoint(t_ns, setpoint_lpm.value_at(t_ns))
        record = sup.control(t_ns)
        # Published at t_k, stamped t_k: used from the next control instant on.
        sup.on_measurement(t_ns, t_ns, meas)
        duty = record.step.duty_pct
        rows.append(trace_row(t_ns, record.step, flow, meas, record.compute_s))
    return trace_from_rows(rows)


def trace_row(t_ns, step, flow_lpm, measured_lpm, compute_s):
    """The row of :func:`trace_from_rows` for one control instant: ``step`` the
    controller's FlowStep at ``t_ns`` [ns], the true and measured flow [l/min] of that
    instant and the step's wall time [s]."""
    res = step.result
    return (t_ns / 1e9, step.setpoint_lpm, flow_lpm, measured_lpm, step.duty_pct, step.mode,
            res.qp.iterations if res else 0, res.qp.status if res else step.mode,
            res.saturated if res else False, res.qp.violation if res else 0.0, compute_s)


def trace_from_rows(rows):
    """Build a FlowTrace from :func:`trace_row` tuples (t_s, setpoint, flow, measured, duty,
    mode, iterations, status, saturated, violation, compute_s)."""
    cols = list(zip(*rows)) if rows else [()] * 11
    sp = np.array([np.nan if v is None else v for v in cols[1]], dtype=float)
    return FlowTrace(
        t_s=np.array(cols[0], dtype=float), setpoint_lpm=sp,
        flow_lpm=np.array(cols[2], dtype=float), measured_lpm=np.array(cols[3], dtype=float),
        duty_pct=np.array(cols[4], dtype=float), mode=list(cols[5]),
        iterations=np.array(cols[6], dtype=int), status=list(cols[7]),
        saturated=np.array(cols[8], dtype=bool), violation=np.array(cols[9], dtype=float),
        compute_s=np.array(cols[10], dtype=float))


def scenario_figures(trace, u_min_pct=-100.0, u_max_pct=100.0, first_step_end_s=20.0):
    """Figures of a seed-like run: a dict of

    iae_lpm_s: ∫|setpoint - true flow| dt over the run [l/min·s];
    overshoot_pct, settling_s: of the first step (t < first_step_end_s, 2 % band);
    saturated_pct: control steps with the duty on a bound [%];
    max_violation_pct: largest duty excursion outside the bounds [%];
    iterations_mean, iterations_max: solver iterations per control step;
    step_p50_us, step_p99_us, step_max_us: wall time of a control step [µs].
    """
    from sprayer_sim.loops import metrics
    ctl = np.array([m.startswith('control') for m in trace.mode])
    t, r, y = trace.t_s, trace.setpoint_lpm, trace.flow_lpm
    err = np.where(np.isnan(r), 0.0, r - y)
    first = t < first_step_end_s
    target = r[first & ctl][0] if np.any(first & ctl) else np.nan
    overshoot, settling = metrics.step_response_figures(t[first], y[first], 0.0, target)
    p50, p99, p100 = metrics.percentiles(trace.compute_s[ctl] * 1e6, (50, 99, 100))
    return {
        'iae_lpm_s': metrics.iae(t, err),
        'overshoot_pct': overshoot,
        'settling_s': settling,
        'saturated_pct': 100.0 * float(np.mean(trace.saturated[ctl])) if ctl.any() else 0.0,
        'max_violation_pct': metrics.bound_violation(trace.duty_pct, u_min_pct, u_max_pct),
        'iterations_mean': float(np.mean(trace.iterations[ctl])) if ctl.any() else 0.0,
        'iterations_max': int(np.max(trace.iterations[ctl])) if ctl.any() else 0,
        'step_p50_us': p50,
        'step_p99_us': p99,
        'step_max_us': p100,
    }


def noise_figures(trace, from_s):
    """Variance of the duty [%²] and of the flow error (setpoint - true flow) [(l/min)²]
    over the samples at t >= from_s."""
    keep = trace.t_s >= from_s
    return {'duty_var_pct2': float(np.var(trace.duty_pct[keep])),
            'flow_error_var_lpm2': float(np.var(trace.setpoint_lpm[keep] - trace.flow_lpm[keep]))}
