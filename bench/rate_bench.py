"""The application-rate layer: its control step next to the flow GPC's, and the real-time
factor of the whole field pass through the node graph.

The rate step is :meth:`RateSupervisor.control` (inputs picked, rate × speed × width, the
window and gate, the setpoints ahead from the plan and the map, then the flow supervisor's
step); its peer is :meth:`FlowSupervisor.control` with the same GPC on the same inputs. The
graph runs rate_controller, sprayer_plant, field_pass and sim_clock in one process in lock
step over DDS (:func:`~sprayer_sim.harness.rate_graph.run_rate_graph`).
"""

import time

import numpy as np

from bench.report import Goal, table
from sprayer_control.flow.supervisor import FlowSupervisor
from sprayer_control.rate.application import KMH_PER_MS
from sprayer_control.rate.prescription import PrescriptionMap
from sprayer_control.rate.supervisor import flow_config
from sprayer_sim.harness.rate_graph import run_rate_graph
from sprayer_sim.loops.rate_loop import make_supervisor, sprayer_config
from sprayer_sim.plants.sprayer import load_sprayer
from sprayer_sim.scenarios.field_pass import standard_pass

STEPS = 2000
GOAL_RTF = 20.0


def step_times(sprayer='seed_rig', steps=STEPS):
    """(rate step times, flow step times) [s], arrays of shape (steps,)."""
    spec = load_sprayer(sprayer)
    fp = standard_pass(spec.layout, spec.nozzle)
    config = sprayer_config(spec)
    zones = PrescriptionMap.from_zones(fp.zone_polygons(), default_rate_lha=200.0)
    rate = make_supervisor(config, 'gpc_preview', prescription=zones, plan=fp)
    flow = FlowSupervisor(flow_config(rate.config))
    ts_ns = int(spec.sample_time_s * 1e9)
    out = {'rate': [], 'flow': []}
    rng = np.random.default_rng(0)
    for k in range(1, steps + 1):
        t = k * ts_ns
        ts = (t * 1e-9) % fp.duration_s
        meas = 18.7 + 0.1 * rng.standard_normal()
        rate.on_speed(t, t, float(fp.speed_ms(ts)) or 8.0 / KMH_PER_MS)
        rate.on_sections(t, t, (True,) * spec.layout.count)
        rate.on_pose(t, t, *fp.pose(ts))
        t0 = time.perf_counter()
        rate.control(t)
        out['rate'].append(time.perf_counter() - t0)
        rate.on_flow(t, t, meas)
        flow.on_setpoint(t, 18.7)
        t0 = time.perf_counter()
        flow.control(t)
        out['flow'].append(time.perf_counter() - t0)
        flow.on_measurement(t, t, meas)
    return np.array(out['rate']), np.array(out['flow'])


def run(log=print):
    """Measure; return ``(text, goals, data)``."""
    rows, data = [], {}
    for sprayer in ('seed_rig', 'field_24m'):
        r, f = step_times(sprayer)
        data[sprayer] = {'rate_mean_us': r.mean() * 1e6, 'rate_max_us': r.max() * 1e6,
                         'flow_mean_us': f.mean() * 1e6, 'flow_max_us': f.max() * 1e6}
        rows.append([sprayer, r.mean() * 1e6, np.percentile(r, 99) * 1e6, r.max() * 1e6,
                     f.mean() * 1e6, np.percentile(f, 99) * 1e6, f.max() * 1e6])
    graph = run_rate_graph('seed_rig')
    rtf = graph.sim_s / graph.wall_s
    data['graph'] = {'sim_s': graph.sim_s, 'wall_s': graph.wall_s, 'rtf': rtf,
                     'missed': graph.missed}
    text = '\n'.join([
        f'7. Rate controller step (RateSupervisor.control, GPC with preview) next to the flow '
        f'GPC step alone (FlowSupervisor.control), {STEPS} steps each, ROS-free:',
        table([['sprayer', 'rate mean', 'rate p99', 'rate max', 'flow mean', 'flow p99',
                'flow max'], ['', 'µs', 'µs', 'µs', 'µs', 'µs', 'µs']], rows,
              digits=[0, 0, 0, 0, 0, 0, 0]),
        f'Field pass through the node graph (rate_controller, sprayer_plant, field_pass, '
        f'sim_clock; seed_rig): {graph.sim_s:.1f} s simulated in {graph.wall_s:.2f} s wall, '
        f'real-time factor {rtf:.0f}x, {graph.missed} lock-step messages missed.',
    ])
    worst = max(d['rate_max_us'] for k, d in data.items() if k != 'graph')
    goals = [Goal('7 rate step, worst (within the 150 ms step budget)', worst * 1e-3, 150.0,
                  'ms'),
             Goal('7 field pass graph real-time factor', rtf, GOAL_RTF, 'x', kind='at_least')]
    log(text)
    return text, goals, data


if __name__ == '__main__':
    run()
