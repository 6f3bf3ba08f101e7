"""Run one node of the package in its own process, like ``ros2 run``, with timing probes.

``python -m bench.node_proc NODE OUT.json [--until-clock-done] [--events-executor]
[--ros-args ...]`` builds the
node (``flow_controller``, ``flow_plant``, ``boom_controller``, ``boom_plant``,
``ultrasonic_sensor`` or ``sim_clock``) in a subclass that records, on the wall clock
(``time.time_ns``, the clock ROS stamps with when not on simulated time):

* the start of every call of the node's periodic callback and its end;
* the publication time of every message of the node's main output (a controller's command,
  a plant's measurement, the sensor's Range, the clock's /clock);
* the receive time and header stamp of every message on the input it reacts to;
* for the controllers, per control step the stamp of the measurement used, the mode and the
  compute time the node measured.

It spins a SingleThreadedExecutor (what ``rclpy.spin`` uses; rclpy's EventsExecutor with
``--events-executor``) until SIGTERM or SIGINT (or, with ``--until-clock-done``, until the
clock has played its duration), then writes the records to OUT.json (and creates
OUT.json.first once the first output is published). Nothing here changes what the node
does.
"""

import time

T_EXEC_NS = time.time_ns()          # as early as possible: the interpreter has just started

import json  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402

#: node name -> (module, class, periodic callback, main publisher attribute,
#: input callbacks recorded)
NODES = {
    'flow_controller': ('sprayer_control.nodes.flow_controller', 'FlowControllerNode',
                        '_on_timer', '_command_pub', ('_on_measurement',)),
    'boom_controller': ('sprayer_control.nodes.boom_controller', 'BoomControllerNode',
                        '_on_timer', '_command_pub', ('_on_height', '_on_cylinder')),
    'flow_plant': ('sprayer_sim.nodes.flow_plant', 'FlowPlantNode', '_on_timer',
                   '_measured_pub', ('_on_command',)),
    'boom_plant': ('sprayer_sim.nodes.boom_plant', 'BoomPlantNode', '_on_timer',
                   '_cylinder_pub', ('_on_command',)),
    'ultrasonic_sensor': ('sprayer_sim.nodes.ultrasonic_sensor', 'UltrasonicSensorNode',
                          '_on_timer', '_range_pub', ('_on_truth',)),
    'sim_clock': ('sprayer_sim.nodes.sim_clock', 'SimClockNode', '_on_pump', '_clock_pub', ()),
}


class Probe:
    """The records of one node (lists of integers in ns unless said otherwise)."""

    def __init__(self):
        self.starts, self.ends, self.publishes = [], [], []
        self.received = {}            # callback name -> [(receive_ns, stamp_ns)]
        self.steps = []               # [(start_ns, measurement_stamp_ns, mode, compute_s)]

    def as_dict(self):
        return {'starts': self.starts, 'ends': self.ends, 'publishes': self.publishes,
                'received': self.received, 'steps': self.steps}


class _TimedPublisher:
    """Forwards to a publisher and records when each publish returned; after the first,
    creates the file ``first_flag`` (so that a parent can wait for it)."""

    def __init__(self, inner, sink, first_flag=None):
        self._inner, self._sink, self._flag = inner, sink, first_flag

    def publish(self, msg):
        self._inner.publish(msg)
        self._sink.append(time.time_ns())
        if self._flag is not None:
            open(self._flag, 'w').close()
            self._flag = None

    def __getattr__(self, name):
        return getattr(self._inner, name)


def _stamp(msg):
    header = getattr(msg, 'header', None)
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec if header else None


def instrumented(name, first_flag=None):
    """The node class of ``name`` subclassed with a :class:`Probe` at ``self.probe``;
    ``first_flag``: a path created when the node's main output is first published."""
    import importlib
    module, cls_name, periodic, pub_attr, inputs = NODES[name]
    base = getattr(importlib.import_module(module), cls_name)

    def __init__(self, **kwargs):
        self.probe = Probe()
        self._probe_stamp = None
        base.__init__(self, **kwargs)
        setattr(self, pub_attr, _TimedPublisher(getattr(self, pub_attr), self.probe.publishes,
                                                first_flag))
        if hasattr(self, 'step_observers'):
            self.step_observers.append(self._probe_observe)

    def on_periodic(self):
        self.probe.starts.append(time.time_ns())
        getattr(base, periodic)(self)
        self.probe.ends.append(time.time_ns())

    def observe(self, rec):
        start = self.probe.starts[-1] if self.probe.starts else None
        self.probe.steps.append((start, rec.measurement_stamp_ns, rec.step.mode, rec.compute_s))

    attrs = {'__init__': __init__, periodic: on_periodic, '_probe_observe': observe}
    for callback in inputs:
        def on_input(self, msg, _callback=callback):
            self.probe.received.setdefault(_callback, []).append((time.time_ns(), _stamp(msg)))
            getattr(base, _callback)(self, msg)
        attrs[callback] = on_input
    return type(f'Probed{cls_name}', (base,), attrs)


def main(argv=None):
    """Entry point; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = []
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        argv, ros_args = argv[:i], argv[i:]
    until_done = '--until-clock-done' in argv
    events = '--events-executor' in argv
    argv = [a for a in argv if a not in ('--until-clock-done', '--events-executor')]
    name, out = argv
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from rclpy.signals import SignalHandlerOptions
    t_imported = time.time_ns()
    cls = instrumented(name, out + '.first')
    t_module = time.time_ns()
    rclpy.init(args=['node_proc'] + ros_args, signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.append(True))
    node = cls()
    t_ready = time.time_ns()
    executor = EventsExecutor() if events else SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop and not (until_done and node.done):
            executor.spin_once(timeout_sec=0.05)
    finally:
        record = {'node': name, 't_exec_ns': T_EXEC_NS, 't_imported_ns': t_imported,
                  't_module_ns': t_module, 't_ready_ns': t_ready, 't_end_ns': time.time_ns(),
                  **node.probe.as_dict()}
        if name == 'sim_clock':
            record.update({'ticks': node.ticks, 'missed': node.missed,
                           'sim_ns': node.now_ns, 'start_wall': node._start_wall,
                           'done_monotonic': time.monotonic()})
        with open(out, 'w') as fh:
            json.dump(record, fh)
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
