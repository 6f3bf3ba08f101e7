"""Controller nodes as real processes: any /clock value, and parameter sets that take long
to prepare, leave them running, commanding on time, and stopping cleanly."""

from contextlib import contextmanager
import os
import signal
import subprocess
import sys
import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rcl_interfaces.srv import SetParametersAtomically
from rosgraph_msgs.msg import Clock

import msg_defs
from sprayer_sim.harness.graph import pick_domain_id

NODES = {'flow_controller': ('sprayer_control.nodes.flow_controller',
                             msg_defs.FLOW_CONTROLLER_DIAGNOSTIC, msg_defs.FLOW_VALVE_COMMAND),
         'boom_controller': ('sprayer_control.nodes.boom_controller',
                             msg_defs.BOOM_CONTROLLER_DIAGNOSTIC, msg_defs.BOOM_VALVE_COMMAND)}


@contextmanager
def node_processes(names, *params):
    """Start the nodes ``names`` (each with ``params``) as processes on one private DDS
    domain; yield ({name: process}, probe node, spin(seconds)) with the probe in a private
    context on the same domain."""
    domain = pick_domain_id(150, 199)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    procs = {}
    for name in names:
        args = [sys.executable, '-m', NODES[name][0], '--ros-args']
        for p in params:
            args += ['-p', p]
        procs[name] = subprocess.Popen(args, env=env, stdout=subprocess.PIPE,
                                       stderr=subprocess.STDOUT, text=True)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    probe = Node('probe', context=ctx)
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(probe)

    def spin(seconds):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
    try:
        yield procs, probe, spin
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in procs.values():
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            proc.stdout.close()
        executor.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown(context=ctx)


def _statuses(received, name):
    return [s for m in received for s in m.status if s.name == name]


def _output(proc):
    """What ``proc`` printed, for a failed assertion: a process still running is killed
    first (its pipe is only at its end once it is gone; read before, it blocks the test
    instead of failing it)."""
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    return proc.stdout.read()


def test_every_clock_value_leaves_the_node_running_and_reported():
    """Both controller nodes on one /clock (one launch: the clock's ticks and the start-up
    are shared; each node is asserted on its own topics and diagnostics)."""
    with node_processes(sorted(NODES), 'use_sim_time:=true') as (procs, probe, spin):
        clock = probe.create_publisher(Clock, msg_defs.CLOCK.name, msg_defs.CLOCK.qos)
        diags, commands = [], {name: [] for name in NODES}
        msg_defs.subscription(probe, msg_defs.DIAGNOSTICS, diags.append)
        for name, (_, _, command) in NODES.items():
            msg_defs.subscription(probe, command, commands[name].append)
        deadline = time.monotonic() + 30.0
        while probe.count_subscribers(msg_defs.CLOCK.name) < len(NODES) or \
                any(probe.count_publishers(command.name) == 0
                    for _, _, command in NODES.values()):
            for proc in procs.values():
                assert time.monotonic() < deadline and proc.poll() is None, _output(proc)
            spin(0.1)

        def play(times_s):
            for t in times_s:
                msg = Clock()
                msg.clock.sec, msg.clock.nanosec = divmod(int(round(t * 1e9)), 10 ** 9)
                clock.publish(msg)
                # Time for the nodes' processes to take each tick, also on a slow host.
                spin(0.05)
        play([0.1 * k for k in range(1, 25)])
        bad = Clock()
        bad.clock.sec = -5                                     # rclpy refuses it
        # rclpy's time source takes /clock best effort, keep last 1: a tick the node has not
        # taken yet when the next one comes is replaced (on a loaded host the bad one was,
        # and the node rightly counted nothing). So the bad tick is sent again, each time
        # followed by a second of good ones (the diagnostics' period on ROS time), until
        # every node has reported it.
        t, deadline = 2.4, time.monotonic() + 60.0

        def errors(name):
            status = _statuses(diags, NODES[name][1].status_name('/' + name))
            return int({kv.key: kv.value for kv in status[-1].values}.get(
                'callback_errors', 0)) if status else 0
        while not all(errors(name) >= 1 for name in NODES):
            assert time.monotonic() < deadline, {name: errors(name) for name in NODES}
            clock.publish(bad)
            spin(0.2)
            play([t + 0.1 * k for k in range(1, 11)])
            t += 1.0
        play([t - 2.4 + 0.1 * k for k in range(30)])           # back by 2.4 s
        play([1000.0 + 0.1 * k for k in range(25)])            # forward by 998 s
        spin(0.5)
        for name, proc in procs.items():
            assert proc.poll() is None, (name, proc.stdout.read())
            status = _statuses(diags, NODES[name][1].status_name('/' + name))[-1]
            values = {kv.key: kv.value for kv in status.values}
            assert int(values['callback_errors']) >= 1, name
            assert int(values['clock_jumps_back']) >= 1, name
            assert int(values['clock_jumps_forward']) >= 1, name
            assert len(commands[name]) > 20, name
        for proc in procs.values():
            proc.send_signal(signal.SIGINT)
        for name, proc in procs.items():
            assert proc.wait(15) == 0, name
            out = proc.stdout.read()
            assert 'Traceback' not in out and 'cannot start' not in out, (name, out)


def test_a_long_parameter_preparation_never_stops_the_control_timer():
    period = 0.2
    with node_processes(['flow_controller'], f'sample_time_s:={period}') as (procs, probe, spin):
        proc = procs['flow_controller']
        measured = msg_defs.publisher(probe, msg_defs.FLOW_MEASURED)
        setpoint = msg_defs.publisher(probe, msg_defs.FLOW_SETPOINT)
        stamps = []
        msg_defs.subscription(probe, msg_defs.FLOW_VALVE_COMMAND,
                              lambda m: stamps.append(msg_defs.stamp_ns(m)))
        client = probe.create_client(SetParametersAtomically,
                                     '/flow_controller/set_parameters_atomically')
        deadline = time.monotonic() + 30.0
        while not client.service_is_ready() or not stamps:
            assert time.monotonic() < deadline and proc.poll() is None, _output(proc)
            spin(0.1)

        def feed(seconds):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                stamp = probe.get_clock().now().to_msg()
                measured.publish(msg_defs.joint_state(msg_defs.FLOW_MEASURED, stamp,
                                                      velocity=10.0 / msg_defs.LPM_PER_M3S))
                setpoint.publish(msg_defs.FLOW_SETPOINT.msg_type(data=15.0 /
                                                                 msg_defs.LPM_PER_M3S))
                spin(period / 2)
        feed(1.0)
        start, t0 = len(stamps), time.monotonic()
        replies = []
        for params in ([('n2', 1000), ('nu', 1000)],
                       [('solver', 'gpad'), ('gpad_stop', 'gap'), ('e0', 1e-300),
                        ('max_iter', 1000000)]):
            request = SetParametersAtomically.Request(parameters=[
                Parameter(k, value=v).to_parameter_msg() for k, v in params])
            future = client.call_async(request)
            deadline = time.monotonic() + 60.0
            while not future.done():
                assert time.monotonic() < deadline
                feed(0.2)
            replies.append(future.result().result)
        feed(0.5)
        assert proc.poll() is None, proc.stdout.read()
        for result in replies:                            # refused, with the figures
            assert not result.successful and 'budget' in result.reason, result.reason
        # A command every period all along (a one-thread node misses most of them while it
        # prepares: seconds). The gap bound leaves a period for a machine that is busy
        # elsewhere: the timer itself is not real-time.
        expected = (time.monotonic() - t0) / period
        assert len(stamps) - start >= 0.8 * expected, (len(stamps) - start, expected)
        # Every interval, from the command before the first update to now (the node stamps
        # its commands on the same system clock as the probe's).
        now_ns = probe.get_clock().now().nanoseconds
        edges = stamps[start - 1:] + [now_ns]
        gaps = [(b - a) * 1e-9 for a, b in zip(edges, edges[1:])]
        assert max(gaps) <= 3 * period, max(gaps)


def test_wrong_lifecycle_requests_leave_the_process_running_and_shutdown_ends_it():
    """By id, transitions the state does not have (activate, deactivate, cleanup before
    configure; id 99): refused, the node runs on and is quiet; configured and active it
    commands; deactivated it is quiet again; shut down, the process ends with 0 and says so."""
    with node_processes(['flow_controller'], 'autostart:=false') as (procs, probe, spin):
        proc = procs['flow_controller']
        client = probe.create_client(ChangeState, '/flow_controller/change_state')
        commands = []
        msg_defs.subscription(probe, msg_defs.FLOW_VALVE_COMMAND, commands.append)
        deadline = time.monotonic() + 30.0
        while not client.service_is_ready():
            assert time.monotonic() < deadline and proc.poll() is None, _output(proc)
            spin(0.1)

        def request(transition_id):
            future = client.call_async(ChangeState.Request(
                transition=Transition(id=transition_id)))
            end = time.monotonic() + 10.0
            while not future.done():
                assert time.monotonic() < end and proc.poll() is None, _output(proc)
                spin(0.02)
            return future.result().success
        T = Transition
        assert [request(i) for i in (T.TRANSITION_ACTIVATE, T.TRANSITION_DEACTIVATE,
                                     T.TRANSITION_CLEANUP, 99)] == [False] * 4
        spin(1.0)
        assert proc.poll() is None and commands == []
        assert request(T.TRANSITION_CONFIGURE) and request(T.TRANSITION_ACTIVATE)
        spin(1.0)
        assert len(commands) >= 2                    # every 0.3 s
        assert request(T.TRANSITION_DEACTIVATE)
        spin(0.2)
        quiet = len(commands)
        spin(1.0)
        assert len(commands) == quiet and commands[-1].effort[0] == 0.0    # the hold, once
        assert not request(T.TRANSITION_DEACTIVATE)
        assert request(T.TRANSITION_INACTIVE_SHUTDOWN)
        assert proc.wait(10) == 0
        out = proc.stdout.read()
        assert 'Traceback' not in out and 'never retrieved' not in out, out
        assert out.count('refused') == 5 and 'shut down from inactive: finalized' in out, out


#: Every node executable's module, with the stop signals it gets (a terminal's Ctrl-C, then
#: ros2 launch's; a service manager's SIGTERM; mixed).
STOPS = [('sprayer_control.nodes.flow_controller', ['SIGINT']),
         ('sprayer_control.nodes.boom_controller', ['SIGINT', 'SIGINT']),
         ('sprayer_sim.nodes.flow_plant', ['SIGTERM']),
         ('sprayer_sim.nodes.boom_plant', ['SIGINT', 'SIGTERM']),
         ('sprayer_sim.nodes.ultrasonic_sensor', ['SIGTERM', 'SIGINT']),
         ('sprayer_sim.nodes.sim_clock', ['SIGINT', 'SIGINT']),
         ('sprayer_control.nodes.flow_controller', ['SIGINT', 'SIGINT']),
         ('sprayer_control.nodes.boom_controller', ['SIGTERM'])]


def _start(module, *args, domain=None):
    domain = pick_domain_id(150, 199) if domain is None else domain
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    return subprocess.Popen([sys.executable, '-m', module, *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_every_node_stops_cleanly_on_sigint_once_or_twice_and_sigterm():
    domain = pick_domain_id(150, 199)
    procs = [(_start(module, domain=domain), signals) for module, signals in STOPS]
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    probe = Node('probe', context=ctx)
    try:
        deadline = time.monotonic() + 60.0               # all up and spinning
        while len(probe.get_node_names_and_namespaces()) < len(STOPS) + 1:
            assert time.monotonic() < deadline
            time.sleep(0.2)
        for proc, signals in procs:
            assert proc.poll() is None
            for name in signals:
                proc.send_signal(getattr(signal, name))
                time.sleep(0.01)
        for (proc, signals), (module, _) in zip(procs, STOPS):
            code = proc.wait(15)
            out = proc.stdout.read()
            assert code == 0 and 'Traceback' not in out and 'Error' not in out and \
                'never retrieved' not in out, (module, signals, code, out)
    finally:
        probe.destroy_node()
        rclpy.try_shutdown(context=ctx)
        for proc, _ in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()


@pytest.mark.parametrize('case', ['bad value', 'broken file', 'unknown topic'])
def test_a_start_up_error_is_one_fatal_line_under_the_node_name(tmp_path, case):
    broken = tmp_path / 'broken.yaml'
    broken.write_text('/**/flow_controller:\n  ros__parameters:\n    n2: [1\n')
    module, args, name = {
        'bad value': ('sprayer_control.nodes.flow_controller', ['-p', 'nu:=0'],
                      'flow_controller'),
        'broken file': ('sprayer_control.nodes.flow_controller',
                        ['--params-file', str(broken)], 'flow_controller'),
        'unknown topic': ('sprayer_sim.nodes.sim_clock',
                          ['-p', 'lockstep_topics:=[left/flow/nothing]',
                           '-p', 'lockstep_periods_s:=[0.1]'], 'sim_clock')}[case]
    proc = _start(module, '--ros-args', *args)
    code = proc.wait(30)
    out = proc.stdout.read().strip()
    proc.stdout.close()
    fatal = [line for line in out.splitlines() if 'FATAL' in line]
    assert code == 1 and 'Traceback' not in out, out
    assert len(fatal) == 1 and f'[{name}]' in fatal[0] and 'cannot start' in fatal[0], out


def test_a_misspelled_parameter_is_named_in_a_warning(tmp_path):
    params = tmp_path / 'typo.yaml'
    params.write_text('/**/flow_controller:\n  ros__parameters:\n    lamda: 2.0\n')
    proc = _start('sprayer_control.nodes.flow_controller', '--ros-args', '-p', 'nuu:=3',
                  '--params-file', str(params))
    try:
        out, deadline = '', time.monotonic() + 30.0
        while 'unknown parameter' not in out:
            assert time.monotonic() < deadline and proc.poll() is None, out
            out += proc.stdout.readline()
        assert "'lamda'" in out and "'nuu'" in out and 'WARN' in out, out
        assert proc.poll() is None                       # a warning, the node runs on
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(15) == 0
        proc.stdout.close()


ENTRIES = [('sprayer_control.nodes.entry', 'boom_controller'),
           ('sprayer_control.nodes.entry', 'flow_controller'),
           ('sprayer_sim.nodes.entry', 'flow_plant'), ('sprayer_sim.nodes.entry', 'sim_clock')]


def _catches(pid, signum):
    """Whether process ``pid`` has a handler for ``signum`` (Linux: SigCgt), None once gone."""
    try:
        with open(f'/proc/{pid}/status') as f:
            for line in f:
                if line.startswith('SigCgt:'):
                    return bool(int(line.split()[1], 16) >> (signum - 1) & 1)
    except OSError:
        return None
    return False


def _entry(module, name, env):
    """The executable ``name`` as its console script starts it."""
    code = f'from {module} import {name} as main; raise SystemExit(main())'
    return subprocess.Popen([sys.executable, '-c', code], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)


def _handler_time(start, timeout_s=30.0):
    """Wall time from ``start()`` (it returns a process) to the process's SIGTERM handler
    [s]; the process is killed."""
    t0 = time.monotonic()
    proc = start()
    try:
        while not _catches(proc.pid, signal.SIGTERM):
            assert time.monotonic() - t0 < timeout_s and proc.poll() is None
            time.sleep(0.0005)
        return time.monotonic() - t0
    finally:
        proc.kill()
        proc.wait()
        if proc.stdout:
            proc.stdout.close()


LINUX_PROC = pytest.mark.skipif(not os.path.exists('/proc/self/status'),
                                reason='reads signal handlers from /proc (Linux)')


@LINUX_PROC
def test_the_stop_handlers_are_in_place_as_early_as_the_interpreter_allows():
    """From exec to the SIGTERM handler: the executable's (before numpy, scipy and rclpy
    load) against an interpreter that installs one in its first line, one process at a time
    (the best of three each: the machine's load only adds; taken in turns, so that a change
    of the load meets both)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(pick_domain_id(150, 199)))
    bare = 'import signal, time; signal.signal(signal.SIGTERM, print); time.sleep(30)'
    bare_s, entry_s = [], []
    for _ in range(3):
        bare_s.append(_handler_time(lambda: subprocess.Popen([sys.executable, '-c', bare],
                                                             env=env)))
        entry_s.append(_handler_time(lambda: _entry('sprayer_control.nodes.entry',
                                                    'flow_controller', env)))
    assert min(entry_s) <= min(bare_s) + 0.05, (entry_s, bare_s)


@LINUX_PROC
@pytest.mark.parametrize('signals', [['SIGTERM'], ['SIGINT', 'SIGINT']])
def test_a_stop_signal_a_quarter_second_after_exec_ends_the_executable_quietly(signals):
    """The case as it was found: 0.25 s after exec the node was still importing numpy,
    scipy and rclpy (and a SIGTERM killed it, a second SIGINT gave -2). On a loaded host
    the interpreter's own start, which no handler covers (docs/ros.md), can take longer:
    then the signals come as soon as the handler is in place."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(pick_domain_id(150, 199)))
    t0 = time.monotonic()
    proc = _entry('sprayer_control.nodes.entry', 'flow_controller', env)
    while not _catches(proc.pid, signal.SIGTERM):
        assert time.monotonic() - t0 < 30.0 and proc.poll() is None, _output(proc)
        time.sleep(0.0005)
    time.sleep(max(0.0, t0 + 0.25 - time.monotonic()))
    for name in signals:
        proc.send_signal(getattr(signal, name))
        time.sleep(0.002)
    code = proc.wait(30)
    out = proc.stdout.read()
    proc.stdout.close()
    assert code == 0 and 'Traceback' not in out, (code, out)


#: (executable, the stop signals it gets, their delay after its SIGTERM handler is in
#: place [s]): from the import of numpy, scipy and rclpy through rclpy's initialisation
#: and the node's design to its first spin, once, twice, mixed.
START_UP_STOPS = [
    ('sprayer_control.nodes.entry', 'flow_controller', ['SIGTERM'], 0.0),
    ('sprayer_control.nodes.entry', 'flow_controller', ['SIGINT', 'SIGINT'], 0.0),
    ('sprayer_control.nodes.entry', 'boom_controller', ['SIGINT'], 0.02),
    ('sprayer_sim.nodes.entry', 'flow_plant', ['SIGTERM', 'SIGINT'], 0.05),
    ('sprayer_control.nodes.entry', 'flow_controller', ['SIGINT', 'SIGINT'], 0.1),
    ('sprayer_sim.nodes.entry', 'sim_clock', ['SIGTERM'], 0.25),
    ('sprayer_control.nodes.entry', 'boom_controller', ['SIGINT', 'SIGTERM'], 0.5),
    ('sprayer_control.nodes.entry', 'flow_controller', ['SIGTERM'], 1.0),
    ('sprayer_control.nodes.entry', 'flow_controller', ['SIGINT', 'SIGINT'], 2.0),
    ('sprayer_sim.nodes.entry', 'flow_plant', ['SIGTERM', 'SIGTERM'], 3.0)]


@LINUX_PROC
def test_a_stop_signal_at_any_moment_of_start_up_ends_the_executable_quietly():
    """Exit code 0, no traceback, however early the signals come once the package's first
    line has run (before it the interpreter itself is starting: see docs/ros.md)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(pick_domain_id(150, 199)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    procs = [_entry(module, name, env) for module, name, _, _ in START_UP_STOPS]
    try:
        t0, handled, sent = time.monotonic(), [None] * len(procs), [False] * len(procs)
        while not all(sent):
            assert time.monotonic() - t0 < 60.0
            now = time.monotonic()
            for i, (_, name, signals, delay_s) in enumerate(START_UP_STOPS):
                proc = procs[i]
                if handled[i] is None and _catches(proc.pid, signal.SIGTERM):
                    handled[i] = now
                if not sent[i] and handled[i] is not None and now >= handled[i] + delay_s:
                    assert proc.poll() is None, (name, proc.stdout.read())
                    for signame in signals:
                        proc.send_signal(getattr(signal, signame))
                        time.sleep(0.002)
                    sent[i] = True
            time.sleep(0.001)
        for proc, (_, name, signals, delay_s) in zip(procs, START_UP_STOPS):
            code = proc.wait(30)
            out = proc.stdout.read()
            assert code == 0 and 'Traceback' not in out, (name, signals, delay_s, code, out)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()


#: A node module whose import takes the stop signal inside a weakref callback, where
#: Python cannot propagate the KeyboardInterrupt (importlib's module locks use them: the
#: case start-up signals met by chance).
SWALLOWING_IMPORT = """
import os, signal, weakref
class Lock:
    pass
lock = Lock()
def callback(ref):
    os.kill(os.getpid(), signal.SIGINT)
    sum(range(100000))                  # the handler runs in here
ref = weakref.ref(lock, callback)
del lock
def main():
    print('main ran')
    return 3
"""


def test_a_stop_the_interrupted_code_swallows_still_ends_the_start_up_quietly(tmp_path):
    (tmp_path / 'swallowing_node.py').write_text(SWALLOWING_IMPORT)
    code = ('from sprayer_control.ros.entry import run_quietly; '
            'raise SystemExit(run_quietly("swallowing_node"))')
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(tmp_path)] + [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p]))
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         env=env, timeout=60)
    assert out.returncode == 0, out
    assert 'Traceback' not in out.stderr and 'Exception ignored' not in out.stderr, out
    assert 'main ran' not in out.stdout


def test_each_executable_entry_says_what_its_node_module_says():
    import importlib
    for module, name in ENTRIES + [('sprayer_sim.nodes.entry', 'boom_plant'),
                                   ('sprayer_sim.nodes.entry', 'ultrasonic_sensor')]:
        entry = getattr(importlib.import_module(module), name)
        node = importlib.import_module(f'{module.rsplit(".", 1)[0]}.{name}')
        assert entry.__doc__.strip() == node.__doc__.strip().splitlines()[0], name
