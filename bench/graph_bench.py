"""Figures 4 and 5: the full flow + boom node graph, on simulated and on wall time.

* Simulated time: both loops in one graph with one ``sim_clock`` (step 10 ms, which divides
  the flow period 0.3 s, the boom period 10 ms and the sensor period 20 ms) whose
  lock-step list holds every stamped topic of both loops, over the flow loop's standard
  scenario (seed 000: 60 s, setpoints 15 / 20 / 15 l/min; the boom crosses seed 001's
  contour ridge in its first 10 s). Run twice: in one process (``SimGraph``, what the tests
  and the demo use) and one node per process (``ros2 run`` style, the first
  :data:`PROCESS_SIM_DURATION_S` only). Real-time factor:
  simulated time over the wall time from the first tick to the last. "No control step
  lost": both controllers stepped at every one of their control instants exactly once and
  the clock missed no lock-step message.
* Wall time, nominal rates, one node per process, no sim_clock (a helper in this process
  publishes the flow setpoint, 15 l/min, every 0.5 s; the boom keeps its default 1 m):
  per control step, on the wall clock,

  - latency = (receipt of the measurement at the controller - its stamp, the sample
    instant) + (publication of the command - start of the control step): the time the
    software adds between a sample and the command computed from it. Not included: the
    wait of the measurement in the controller's buffer until the next control instant
    (two free-running timers, so up to one period), reported apart as "wait";
  - jitter = |interval between two starts of the node's periodic callback - its period|;
  - CPU use of each node's process over the window (psutil: user + system time / wall);
  - start-up: process start (just before ``Popen``) to the node built and to its first
    output, and the compute time of the first control step apart from the others.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np
import yaml

from bench.report import fmt, Goal, table

REPO = Path(__file__).resolve().parents[1]
DURATION_S = 60.0
#: The one-node-per-process graph on simulated time runs the boom's crossing only: each
#: tick costs milliseconds there (see the README), and a lost message costs 2 s.
PROCESS_SIM_DURATION_S = 10.0
WALL_WARMUP_S = 2.0
WALL_WINDOW_S = 60.0
#: DDS domains of the bench's node processes (:func:`_env`).
DOMAINS = range(215, 224)
#: Start order of the wall-time graph (each node starts once the previous one published).
START_ORDER = ('flow_plant', 'flow_controller', 'boom_plant', 'ultrasonic_sensor',
               'boom_controller')
RTF_GOAL = 20.0
LATENCY_GOAL_MS = 2.0
JITTER_GOAL_MS = 1.0
#: node -> period of its periodic callback [s] (defaults of the parameters).
PERIODS_S = {'flow_controller': 0.3, 'flow_plant': 0.3, 'boom_controller': 0.01,
             'boom_plant': 0.01, 'ultrasonic_sensor': 0.02}
CONTROLLERS = {'flow_controller': '_on_measurement', 'boom_controller': '_on_height'}


def combined_clock_params(duration_s=DURATION_S):
    """sim_clock parameters of the flow + boom graph: the union of both loops' lock-step
    lists, step 10 ms, the flow scenario's setpoint events."""
    from sprayer_control.boom.controller import BOOM_CONTROLLER_PARAMS
    from sprayer_control.flow.controller import FLOW_CONTROLLER_PARAMS
    from sprayer_control.common.params import defaults
    from sprayer_sim.harness.boom_graph import boom_clock_params
    from sprayer_sim.plants.boom import BOOM_PLANT_PARAMS
    from sprayer_sim.harness.flow_graph import clock_params
    from sprayer_sim.plants.flow import FLOW_PLANT_PARAMS
    from sprayer_sim.scenarios.schedule import SEED_FLOW_SETPOINT_LPM
    from sprayer_sim.sensors.ultrasonic import ULTRASONIC_PARAMS
    flow = clock_params(defaults(FLOW_CONTROLLER_PARAMS), defaults(FLOW_PLANT_PARAMS),
                        SEED_FLOW_SETPOINT_LPM, duration_s)
    boom = boom_clock_params(defaults(BOOM_CONTROLLER_PARAMS), defaults(BOOM_PLANT_PARAMS),
                             defaults(ULTRASONIC_PARAMS), duration_s)
    params = dict(flow)
    params['step_s'] = boom['step_s']
    params['lockstep_topics'] = flow['lockstep_topics'] + boom['lockstep_topics']
    params['lockstep_periods_s'] = flow['lockstep_periods_s'] + boom['lockstep_periods_s']
    params['start_delay_s'] = 1.0
    return params


def lost_steps(step_times_ns, period_s, duration_s):
    """Control instants of ``period_s`` in (0, duration_s] that were not stepped exactly
    once (missing or repeated), given the instants stepped [ns]."""
    from sprayer_sim.scenarios.schedule import to_ns
    period, end = to_ns(period_s), to_ns(duration_s)
    expected = set(range(period, end + 1, period))
    seen = {}
    for t in step_times_ns:
        seen[t] = seen.get(t, 0) + 1
    return len(expected - set(seen)) + sum(c - 1 for c in seen.values()) + \
        len(set(seen) - expected)


def run_in_process(duration_s=DURATION_S):
    """The combined graph in one SimGraph: {'rtf', 'lost' (control steps), 'missed'
    (lock-step messages), 'sim_s', 'wall_s'}."""
    from sprayer_control.nodes.boom_controller import BoomControllerNode
    from sprayer_control.nodes.flow_controller import FlowControllerNode
    from sprayer_sim.nodes.boom_plant import BoomPlantNode
    from sprayer_sim.nodes.flow_plant import FlowPlantNode
    from sprayer_sim.harness.graph import SimGraph
    from sprayer_sim.nodes.sim_clock import SimClockNode
    from sprayer_sim.nodes.ultrasonic_sensor import UltrasonicSensorNode
    params = combined_clock_params(duration_s)
    params['start_delay_s'] = 0.3
    flow_t, boom_t = [], []
    with SimGraph() as graph:
        graph.add(FlowControllerNode).step_observers.append(lambda r: flow_t.append(r.t_ns))
        graph.add(FlowPlantNode)
        graph.add(BoomControllerNode).step_observers.append(lambda r: boom_t.append(r.t_ns))
        graph.add(BoomPlantNode)
        graph.add(UltrasonicSensorNode)
        clock = graph.add(SimClockNode, sim_time=False, params=params)
        wall = graph.run_clock(clock, 300.0)
        sim = clock.now_ns / 1e9
        missed = clock.missed
    lost = lost_steps(flow_t, PERIODS_S['flow_controller'], sim) + \
        lost_steps(boom_t, PERIODS_S['boom_controller'], sim)
    return {'rtf': sim / wall, 'lost': lost, 'missed': missed, 'sim_s': sim, 'wall_s': wall}


def _env():
    """The node processes' environment: this tree importable, discovery on this host only,
    a DDS domain in :data:`DOMAINS` (215-223, in the other range Linux leaves free; the
    tests' graphs use 1-101 and 150-199, ``bench/field_launch.py`` 224-232), so that the
    bench's graph and a test suite or a field launch bench running meanwhile never meet."""
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(REPO)] + [p for p in [env.get('PYTHONPATH')] if p])
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(DOMAINS[os.getpid() % len(DOMAINS)])
    return env


class Processes:
    """Nodes started one per process with :mod:`bench.node_proc`; their records at the end."""

    def __init__(self, workdir, env):
        self.workdir, self.env = Path(workdir), env
        self.procs, self.spawn_ns = {}, {}

    def start(self, name, ros_args=(), until_done=False, events=False):
        out = self.workdir / f'{name}.json'
        cmd = [sys.executable, '-m', 'bench.node_proc', name, str(out)]
        cmd += ['--until-clock-done'] if until_done else []
        cmd += ['--events-executor'] if events else []
        cmd += ['--ros-args', *ros_args] if ros_args else []
        self.spawn_ns[name] = time.time_ns()
        self.procs[name] = subprocess.Popen(cmd, env=self.env, cwd=str(REPO),
                                            stdout=subprocess.DEVNULL,
                                            stderr=open(self.workdir / f'{name}.log', 'w'))

    def wait_first_output(self, name, timeout_s=30.0):
        """Block until ``name`` has published its first output (raise on timeout)."""
        flag = self.workdir / f'{name}.json.first'
        end = time.monotonic() + timeout_s
        while not flag.exists():
            if time.monotonic() > end or self.procs[name].poll() is not None:
                raise RuntimeError(f'{name} published nothing within {timeout_s} s: ' +
                                   (self.workdir / f'{name}.log').read_text()[-2000:])
            time.sleep(0.005)

    def stop(self, names=None, timeout_s=20.0):
        names = list(self.procs) if names is None else names
        for n in names:
            if self.procs[n].poll() is None:
                self.procs[n].send_signal(signal.SIGTERM)
        for n in names:
            try:
                self.procs[n].wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.procs[n].kill()
                self.procs[n].wait()

    def records(self):
        import json
        out = {}
        for n in self.procs:
            path = self.workdir / f'{n}.json'
            if not path.exists():
                raise RuntimeError(f'{n} wrote no record; see {self.workdir / (n + ".log")}: '
                                   + (self.workdir / f'{n}.log').read_text()[-2000:])
            out[n] = json.loads(path.read_text())
            out[n]['spawn_ns'] = self.spawn_ns[n]
        return out


def run_processes_sim(duration_s=PROCESS_SIM_DURATION_S, timeout_s=300.0, events=False):
    """The combined graph one node per process on simulated time: the same dict as
    :func:`run_in_process`.

    events: spin each node with rclpy's EventsExecutor instead of the SingleThreadedExecutor
    of ``rclpy.spin`` (what the nodes' ``main()`` uses)."""
    with tempfile.TemporaryDirectory(prefix='sprayer-bench-') as tmp:
        clock = combined_clock_params(duration_s)
        doc = {n: {'ros__parameters': {'use_sim_time': True}} for n in PERIODS_S}
        doc['sim_clock'] = {'ros__parameters': dict(clock, use_sim_time=False)}
        params = Path(tmp) / 'graph.yaml'
        params.write_text(yaml.safe_dump(doc))
        procs = Processes(tmp, _env())
        for n in PERIODS_S:
            procs.start(n, ['--params-file', str(params)], events=events)
        procs.start('sim_clock', ['--params-file', str(params)], until_done=True, events=events)
        try:
            procs.procs['sim_clock'].wait(timeout_s)
        finally:
            procs.stop()
        rec = procs.records()
    c = rec['sim_clock']
    sim = c['sim_ns'] / 1e9
    wall = c['done_monotonic'] - c['start_wall']
    from sprayer_sim.scenarios.schedule import to_ns
    lost = 0
    for name in CONTROLLERS:
        # The probe sees wall times, not the simulated instants of the steps: count the
        # steps against the control instants in (0, sim].
        expected = c['sim_ns'] // to_ns(PERIODS_S[name])
        lost += abs(len(rec[name]['steps']) - expected)
    return {'rtf': sim / wall, 'lost': lost, 'missed': c['missed'], 'sim_s': sim,
            'wall_s': wall}


def _setpoint_publisher(env):
    """(spin, close): a node in this process publishing the flow setpoint every 0.5 s."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import Float64
    import msg_defs
    context = Context()
    rclpy.init(context=context, domain_id=int(env['ROS_DOMAIN_ID']))
    node = Node('bench_setpoint', context=context)
    pub = msg_defs.publisher(node, msg_defs.FLOW_SETPOINT)
    node.create_timer(0.5, lambda: pub.publish(Float64(data=15.0 / msg_defs.LPM_PER_M3S)))
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def spin(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)

    def close():
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    return spin, close


def run_processes_wall(warmup_s=WALL_WARMUP_S, window_s=WALL_WINDOW_S):
    """The five nodes one per process on wall time, started one after the other in
    :data:`START_ORDER` (each once the previous one has published, so that each start-up
    is measured on a machine not busy starting other nodes); returns the records, the
    window [ns] and the CPU use [%] of each node over it."""
    import psutil
    env = _env()
    with tempfile.TemporaryDirectory(prefix='sprayer-bench-') as tmp:
        procs = Processes(tmp, env)
        spin, close = _setpoint_publisher(env)
        try:
            for n in START_ORDER:
                procs.start(n)
                while not (Path(tmp) / f'{n}.json.first').exists():
                    spin(0.01)
                    if procs.procs[n].poll() is not None:
                        procs.wait_first_output(n)       # raises with the node's log
            spin(warmup_s)
            ps = {n: psutil.Process(p.pid) for n, p in procs.procs.items()}
            cpu0 = {n: sum(p.cpu_times()[:2]) for n, p in ps.items()}
            w0 = time.time_ns()
            spin(window_s)
            w1 = time.time_ns()
            cpu = {n: 100.0 * (sum(p.cpu_times()[:2]) - cpu0[n]) / ((w1 - w0) * 1e-9)
                   for n, p in ps.items()}
        finally:
            procs.stop()
            close()
        rec = procs.records()
    return rec, (w0, w1), cpu


def latency_figures(record, input_callback, window):
    """Per control step in the window: (latency, wait, transport, step) [ms] arrays, see the
    module doc; transport = measurement receipt - stamp, step = command publication - step
    start (latency = transport + step)."""
    recv = {}
    for r_ns, stamp in record['received'].get(input_callback, []):
        recv.setdefault(stamp, r_ns)
    lat, wait, transport, step = [], [], [], []
    n = min(len(record['starts']), len(record['publishes']), len(record['steps']))
    for i in range(n):
        start, stamp, mode, _ = record['steps'][i]
        if not (window[0] <= start <= window[1]) or mode != 'control' or stamp not in recv:
            continue
        pub = record['publishes'][i]
        transport.append(recv[stamp] - stamp)
        step.append(pub - start)
        lat.append(transport[-1] + step[-1])
        wait.append(start - recv[stamp])
    return tuple(np.array(x) * 1e-6 for x in (lat, wait, transport, step))


def jitter_ms(starts_ns, period_s, window):
    """|interval between consecutive starts - period| [ms] for starts in the window."""
    s = np.array([t for t in starts_ns if window[0] <= t <= window[1]], dtype=float)
    if s.size < 2:
        return np.array([])
    return np.abs(np.diff(s) * 1e-9 - period_s) * 1e3


def startup_figures(record):
    """Start-up of one node [ms from process start]: interpreter up, rclpy imported, the
    node's module imported (numpy, scipy, the solver), node built, first output; and, for a
    controller, the first control step's compute time and the median of the others [µs]."""
    sp = record['spawn_ns']
    out = {'interpreter_ms': (record['t_exec_ns'] - sp) * 1e-6,
           'rclpy_ms': (record['t_imported_ns'] - sp) * 1e-6,
           'module_ms': (record['t_module_ns'] - sp) * 1e-6,
           'ready_ms': (record['t_ready_ns'] - sp) * 1e-6,
           'first_output_ms': ((record['publishes'][0] - sp) * 1e-6
                               if record['publishes'] else float('nan'))}
    control = [s for s in record['steps'] if s[2] == 'control']
    if control:
        out['first_control_step_us'] = control[0][3] * 1e6
        out['other_steps_p50_us'] = float(np.median([s[3] for s in control[1:]])) * 1e6 \
            if len(control) > 1 else float('nan')
        out['first_command_mode'] = record['steps'][0][2] if record['steps'] else '-'
    return out


def _p(values, q):
    return float(np.percentile(values, q)) if len(values) else float('nan')


def run(log=print, duration_s=DURATION_S, window_s=WALL_WINDOW_S):
    """Measure figures 4 and 5; return ``(text, goals, data)``."""
    inproc = run_in_process(duration_s)
    multi = run_processes_sim()
    rec, window, cpu = run_processes_wall(window_s=window_s)
    rows = [('one process (SimGraph, EventsExecutor)', inproc['sim_s'], inproc['wall_s'],
             inproc['rtf'], inproc['lost'], inproc['missed']),
            ('one node per process (SingleThreadedExecutor)', multi['sim_s'], multi['wall_s'],
             multi['rtf'], multi['lost'], multi['missed'])]
    text = [f'4. Full flow + boom graph on simulated time ({duration_s:g} s: seed 000\'s '
            'flow scenario, the boom over seed 001\'s contour ridge; one node per process: '
            f'the first {multi["sim_s"]:g} s); sim_clock step 10 ms, lock step on all 6 stamped '
            'topics:',
            table([['graph', 'sim', 'wall', 'RTF', 'control steps lost', 'lock-step missed'],
                   ['', 's', 's', 'x', '', '']], rows, digits=[0, 1, 2, 1, 0, 0])]
    node_rows, data = [], {'sim_in_process': inproc, 'sim_processes': multi, 'nodes': {}}
    for n in PERIODS_S:
        r = rec[n]
        jit = jitter_ms(r['starts'], PERIODS_S[n], window)
        empty = np.array([])
        lat, wait, transport, step = latency_figures(r, CONTROLLERS[n], window) \
            if n in CONTROLLERS else (empty,) * 4
        d = {'cpu_pct': cpu[n], 'jitter_p50_ms': _p(jit, 50), 'jitter_p99_ms': _p(jit, 99),
             'overruns': int(np.sum(jit > 0.5 * PERIODS_S[n] * 1e3)),
             'calls': int(jit.size + 1), 'latency_p50_ms': _p(lat, 50),
             'latency_p99_ms': _p(lat, 99), 'transport_p99_ms': _p(transport, 99),
             'step_p99_ms': _p(step, 99), 'wait_p50_ms': _p(wait, 50), 'steps': int(len(lat)),
             'startup': startup_figures(r)}
        data['nodes'][n] = d
        c = n in CONTROLLERS
        node_rows.append((n, PERIODS_S[n] * 1e3, d['calls'], cpu[n], d['jitter_p50_ms'],
                          d['jitter_p99_ms'], d['overruns'],
                          d['latency_p50_ms'] if c else None, d['latency_p99_ms'] if c else None,
                          d['transport_p99_ms'] if c else None, d['step_p99_ms'] if c else None,
                          d['wait_p50_ms'] if c else None))
    text += [f'   Wall time, nominal rates, one node per process, {window_s:g} s window: '
             'latency = (measurement receipt - its stamp) + (command publication - control '
             'step start); wait = measurement receipt to the control step that uses it '
             '(free-running timers; not in the latency); jitter = |callback interval - '
             'period|; CPU = user + system time of the process / wall time.',
             table([['node', 'period', 'calls', 'CPU', 'jitter p50', 'jitter p99',
                     'late > T/2', 'latency p50', 'latency p99', 'transport p99', 'step p99',
                     'wait p50'],
                    ['', 'ms', '', '% of a core', 'ms', 'ms', '', 'ms', 'ms', 'ms', 'ms', 'ms']],
                   node_rows, digits=[0, 0, 0, 1, 3, 3, 0, 3, 3, 3, 3, 1])]
    su_rows = []
    for n in START_ORDER:
        s = data['nodes'][n]['startup']
        su_rows.append((n, s['interpreter_ms'], s['rclpy_ms'], s['module_ms'], s['ready_ms'],
                        s['first_output_ms'], s.get('first_control_step_us'),
                        s.get('other_steps_p50_us')))
    text += ['5. Start-up, from process start (Popen) on the wall clock, the nodes started one '
             'after the other in this order (each once the previous one has published); the '
             'first control step\'s compute time apart from the median of the others.',
             table([['node', 'interpreter', 'rclpy imported', 'node module imported',
                     'node built', 'first output', 'first control step', 'other steps p50'],
                    ['', 'ms', 'ms', 'ms', 'ms', 'ms', 'us', 'us']], su_rows,
                   digits=[0, 0, 0, 0, 0, 0, 1, 1])]
    worst_lat = max(data['nodes'][n]['latency_p99_ms'] for n in CONTROLLERS)
    worst_jit = max((data['nodes'][n]['jitter_p99_ms'], n) for n in PERIODS_S)
    goals = [
        Goal('4 RTF, graph in one process', inproc['rtf'], RTF_GOAL, 'x', kind='at_least',
             note=f'{inproc["lost"]} steps lost, {inproc["missed"]} missed'),
        Goal('4 RTF, one node per process', multi['rtf'], RTF_GOAL, 'x', kind='at_least',
             note=f'{multi["lost"]} steps lost, {multi["missed"]} missed'),
        Goal('4 control steps lost (both graphs)', inproc['lost'] + multi['lost'] +
             inproc['missed'] + multi['missed'], 0, note='lost steps + missed lock-step msgs'),
        Goal('4 latency p99 (worst controller)', worst_lat, LATENCY_GOAL_MS, 'ms'),
        Goal('4 timer jitter p99 (worst node)', worst_jit[0], JITTER_GOAL_MS, 'ms',
             note=worst_jit[1]),
    ]
    text = '\n'.join(text)
    log(text)
    return text, goals, data


if __name__ == '__main__':
    _, g, _ = run()
    for x in g:
        print(x.name, fmt(x.value, 3), x.text(), x.met)
