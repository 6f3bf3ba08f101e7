"""sim_clock at the edges of a run: the end of its scenario, and with nothing to lock on."""

import os
import subprocess
import sys
import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter

import msg_defs
from sprayer_sim.harness.graph import pick_domain_id
from sprayer_sim.nodes.sim_clock import SimClockNode

STEP_S = 0.01


@pytest.fixture
def graph():
    """A private context, its single-threaded executor, and the nodes added to it."""
    context = Context()
    rclpy.init(context=context, domain_id=pick_domain_id())
    executor = SingleThreadedExecutor(context=context)
    nodes = []

    def add(node):
        nodes.append(node)
        executor.add_node(node)
        return node
    yield context, executor, add
    for node in nodes:
        executor.remove_node(node)
        node.destroy_node()
    executor.shutdown()
    rclpy.try_shutdown(context=context)


def _clock(context, **params):
    params = dict({'use_sim_time': False}, **params)
    return SimClockNode(context=context, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()])


def _spin_until(executor, condition, timeout_s):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline
        executor.spin_once(timeout_sec=0.01)


def test_the_end_of_a_lock_step_scenario_never_fails_the_pump_another_thread_holds(graph):
    """The interleaving of the race, forced: the executor has taken the pump timer as ready
    (a second thread is about to run it) when a lock-step message, in the other thread,
    ends the scenario. The pump must then run harmlessly; cancelling it there made rclpy
    raise "timer is canceled" out of the spin and sim_clock exit 1 (~1 launch in 10)."""
    context, executor, add = graph
    topic = msg_defs.FLOW_MEASURED
    clock = add(_clock(context, step_s=STEP_S, duration_s=STEP_S, start_delay_s=0.0,
                       lockstep_topics=[topic.name], lockstep_periods_s=[STEP_S]))
    producer = add(rclpy.create_node('producer', context=context))
    msg_defs.publisher(producer, topic)
    _spin_until(executor, lambda: clock.now_ns == int(STEP_S * 1e9), 10.0)   # t = 0.01 s armed
    assert not clock.done
    time.sleep(0.05)                                         # the 20 ms pump is due
    deadline = time.monotonic() + 5.0
    while True:
        assert time.monotonic() < deadline
        handler, entity, _ = executor.wait_for_ready_callbacks(timeout_sec=1.0)
        if entity is clock._pump:
            break
        handler()
    msg = topic.msg_type()
    msg.header.stamp.nanosec = clock.now_ns
    clock._on_lockstep(topic.name, msg)                      # "the other thread"
    assert clock.done
    handler()                                                # the pump, already taken
    assert handler.exception() is None
    # Once done, the pump wakes once a second, not every 20 ms.
    assert clock._pump.timer_period_ns == 10**9


def _rates(executor, clock, stamps, window_s):
    """/clock messages received and ticks published per wall second, and simulated
    seconds per wall second, over ``window_s``."""
    stamps.clear()
    t0 = time.monotonic()
    sim0, ticks0 = clock.now_ns, clock.ticks
    while time.monotonic() - t0 < window_s:
        executor.spin_once(timeout_sec=0.005)
    wall = time.monotonic() - t0
    return (len(stamps) / wall, (clock.ticks - ticks0) / wall,
            (clock.now_ns - sim0) / 1e9 / wall)


def test_a_bare_clock_runs_at_real_time(graph):
    """With no lock-step topic nothing paces real_time_factor 0: it free-ran at 11 kHz on a
    whole core. It runs at real time: /clock at 1 / step_s = 100 Hz, one simulated second
    per wall second."""
    context, executor, add = graph
    clock = add(_clock(context, start_delay_s=0.0))
    stamps = []
    listener = add(rclpy.create_node('listener', context=context))
    msg_defs.subscription(listener, msg_defs.CLOCK, lambda m: stamps.append(m.clock))
    _spin_until(executor, lambda: clock.now_ns > 0, 10.0)
    received, published, factor = _rates(executor, clock, stamps, 1.0)
    assert 50.0 < received <= published < 1.2 / STEP_S, (received, published)
    assert 0.5 < factor < 1.2, factor


def test_a_bare_clock_keeps_its_real_time_factor(graph):
    context, executor, add = graph
    clock = add(_clock(context, start_delay_s=0.0, real_time_factor=2.0, step_s=0.02))
    stamps = []
    listener = add(rclpy.create_node('listener', context=context))
    msg_defs.subscription(listener, msg_defs.CLOCK, lambda m: stamps.append(m.clock))
    _spin_until(executor, lambda: clock.now_ns > 0, 10.0)
    received, published, factor = _rates(executor, clock, stamps, 1.0)
    assert 50.0 < received <= published < 1.2 * 2.0 / 0.02, (received, published)
    assert 1.0 < factor < 2.4, factor


def _run_clock(*args, timeout_s):
    env = dict(os.environ, ROS_DOMAIN_ID=str(pick_domain_id(150, 199)),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    proc = subprocess.Popen([sys.executable, '-m', 'sprayer_sim.nodes.sim_clock', '--ros-args',
                             *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        return None, out
    return proc.returncode, out


def test_a_clock_told_to_exit_when_done_ends_its_process():
    """0.3 s of simulated time at real time, then exit 0 (what the launch files shut down
    on), with the time it ended at in the log and no traceback."""
    t0 = time.monotonic()
    code, out = _run_clock('-p', 'duration_s:=0.3', '-p', 'exit_when_done:=true',
                           '-p', 'start_delay_s:=0.0', timeout_s=30.0)
    assert code == 0, out
    assert 'scenario done at t = 0.300 s' in out and 'Traceback' not in out, out
    assert time.monotonic() - t0 < 30.0


def test_a_clock_not_told_to_exit_keeps_running_after_its_scenario():
    code, out = _run_clock('-p', 'duration_s:=0.1', '-p', 'start_delay_s:=0.0',
                           timeout_s=3.0)
    assert code is None, out
