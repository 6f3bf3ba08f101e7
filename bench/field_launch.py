"""``field_sim.launch.py`` run as ``ros2 launch`` runs it, watched from another process: the
rows of docs/launch.md's table of launch runs.

``python -m bench.field_launch [--build DIR] [--runs N] [--rows small,small_rtf4,demo]
[--json OUT]``

Each run starts a watcher (an rclpy node in its own process, on a DDS domain of its own
with localhost discovery) on ``/clock``, ``/diagnostics``, ``<ns>/sections/state`` and
``<ns>/console/counters``, then the launch file through ``launch.LaunchService`` (what
``ros2 launch`` runs) in a second process, and stops the watcher once the launch has ended
by itself; it prints one table row per row of runs, the ranges over the runs, and with
``--json`` writes every run's figures.

Needs what the repository does not install: the Jazzy ``launch`` and ``launch_ros`` packages
importable (docs/launch.md says how). ``--build DIR`` first runs ``colcon build`` of this
checkout into DIR and runs the launches on that install (what sourcing its
``install/setup.bash`` would set); without it, the package installed in the environment.
CI does not run it; ``tests/test_field_launch.py`` checks the figures it takes from a
watched run.
"""

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PACKAGE = 'sprayer_control'
LAUNCH_FILE = 'field_sim.launch.py'
NAMESPACE = 'left'
#: The small field of tests/test_field_graph.py (local metres): 52 x 24 m, a slanted edge.
SMALL_FIELD = {'type': 'Polygon', 'coordinates': [[[0.0, 0.0], [40.0, 0.0], [52.0, 24.0],
                                                   [0.0, 24.0], [0.0, 0.0]]]}
#: The table's rows: {name: launch arguments}; ``{field}`` is the small field's file.
ROWS = {'small': ['field_file:={field}', f'namespace:={NAMESPACE}'],
        'small_rtf4': ['field_file:={field}', f'namespace:={NAMESPACE}',
                       'real_time_factor:=4.0'],
        'demo': ['sprayer:=field_24m', f'namespace:={NAMESPACE}']}
#: The first control steps the table counts held steps over [s of simulated time].
EARLY_S = 14.1
#: DDS domains of the runs: off those the tests pick (1-101, 150-199) and bench.graph_bench's
#: (215-223), in the range Linux leaves free of ephemeral ports (215-232).
DOMAINS = range(224, 233)
#: What a node of the launch logs when it ends without an error (launch's process
#: handler), and what a Python traceback starts with.
CLEAN = 'process has finished cleanly'
TRACEBACK = 'Traceback (most recent call last)'


def _status(summary, node, diagnostic):
    """The values of the last status ``diagnostic`` (a msg_defs Diagnostic) of ``node`` the
    watcher received (a dict of strings; empty when none)."""
    name = diagnostic.status_name(f'/{NAMESPACE}/{node}')
    return summary['last_status'].get(name, {}).get('values', {})


def run_figures(summary):
    """The table's figures of one watched run: ``summary`` is what :func:`watch` writes.

    Returns sim_s (the last /clock) and wall_s (the launch's, start-up included) [s], ticks
    and missed (sim_clock's last status), rtf (its achieved real-time factor), overlap_pct
    and skip_pct (the section controller's last status), volume_l and area_ha (the last
    console counters), held (control steps without a pose, summed over the section
    controller's statuses) and held_early (those of statuses stamped up to
    :data:`EARLY_S`), in_order (every sections/state stamped after the one before)."""
    import msg_defs
    clock = _status(summary, 'sim_clock', msg_defs.SIM_CLOCK_DIAGNOSTIC)
    sections = _status(summary, 'section_controller', msg_defs.SECTION_CONTROLLER_DIAGNOSTIC)
    counters = summary['counters'] or {}
    _, applied, sprayed, _ = msg_defs.COUNTER_JOINTS
    held = summary['held']
    return {'sim_s': summary['clock_last_s'], 'wall_s': summary['wall_s'],
            'ticks': int(clock['ticks']), 'missed': int(clock['missed']),
            'rtf': float(clock['real_time_factor_achieved']),
            'overlap_pct': float(sections['overlap_pct']),
            'skip_pct': float(sections['skip_pct']),
            'volume_l': counters.get(applied, math.nan) * 1000.0,
            'area_ha': counters.get(sprayed, math.nan) / 1e4,
            'held': sum(n for _, n in held),
            'held_early': sum(n for t, n in held if t <= EARLY_S),
            'in_order': summary['state_in_order']}


def _span(values, fmt):
    lo, hi = min(values), max(values)
    return fmt.format(lo) if fmt.format(lo) == fmt.format(hi) else \
        f'{fmt.format(lo)} .. {fmt.format(hi)}'


def table_row(arguments, runs):
    """The docs/launch.md row (markdown) of ``runs`` (:func:`run_figures` of each) launched
    with ``arguments``: ranges over the runs."""
    def col(key, fmt):
        return _span([r[key] for r in runs], fmt)
    simulated = (f'{col("sim_s", "{:.1f}")} s, {col("wall_s", "{:.1f}")} s '
                 f'(start-up included); `sim_clock`\'s achieved real-time factor '
                 f'{col("rtf", "{:.2f}")}')
    held = ', '.join(f'{r["held"]} ({r["held_early"]} in the first {EARLY_S:g} s)'
                     for r in runs)
    watched = (f'{col("ticks", "{:d}")} ticks, {col("missed", "{:d}")} missed; overlap '
               f'{col("overlap_pct", "{:.3f}")} %, skip {col("skip_pct", "{:.3f}")} %; last '
               f'counters {col("volume_l", "{:.2f}")} l, {col("area_ha", "{:.4f}")} ha; held '
               f'steps {held}')
    return f'| `{" ".join(arguments)}` ({len(runs)} runs) | {simulated} | {watched} |'


def checks(runs):
    """One line on how ``runs`` ended (each a :func:`run_figures` with the launch's
    launch_rc, clean (nodes that finished cleanly), tracebacks and load, the 1-minute load
    average at its end)."""
    return (f'exit codes {[r["launch_rc"] for r in runs]}, nodes finished cleanly '
            f'{[r["clean"] for r in runs]}, tracebacks {sum(r["tracebacks"] for r in runs)}, '
            f'sections/state in stamp order in {sum(r["in_order"] for r in runs)} of '
            f'{len(runs)}, load average {_span([r["load"] for r in runs], "{:.1f}")}')


def watch(namespace, out, ready):
    """The watcher: spin until SIGINT or SIGTERM, then write the summary to ``out`` (JSON);
    ``ready`` is created once the subscriptions exist."""
    import copy
    import rclpy
    from rclpy.executors import ExternalShutdownException
    import msg_defs
    rclpy.init()
    node = rclpy.create_node('field_launch_watch')
    s = {'clock_first_wall': None, 'clock_last_s': None, 'clock_n': 0, 'state_n': 0,
         'state_in_order': True, 'state_last_ns': None, 'warnings': {}, 'last_status': {},
         'counters': None, 'held': []}

    def qos(topic):
        q = copy.copy(topic.qos)
        q.depth = 1000
        return q

    def on_clock(msg):
        s['clock_last_s'] = msg.clock.sec + msg.clock.nanosec * 1e-9
        s['clock_n'] += 1

    def on_state(msg):
        t = msg_defs.stamp_ns(msg)
        if s['state_last_ns'] is not None and t <= s['state_last_ns']:
            s['state_in_order'] = False
        s['state_last_ns'] = t
        s['state_n'] += 1

    def on_diagnostics(msg):
        stamp = msg_defs.stamp_ns(msg) / 1e9
        for st in msg.status:
            level = int.from_bytes(st.level, 'little') if isinstance(st.level, bytes) \
                else int(st.level)
            values = {kv.key: kv.value for kv in st.values}
            s['last_status'][st.name] = {'level': level, 'message': st.message,
                                         'values': values}
            if values.get('held_steps', '0') != '0':
                s['held'].append((round(stamp, 3), int(values['held_steps'])))
            if level >= 1:
                w = s['warnings'].setdefault(f'{st.name}: {st.message}', [])
                w.append(round(stamp, 2))

    def on_counters(msg):
        s['counters'] = dict(zip(msg.name, msg.position))

    node.create_subscription(msg_defs.CLOCK.msg_type, msg_defs.CLOCK.name, on_clock,
                             qos(msg_defs.CLOCK))
    node.create_subscription(msg_defs.DIAGNOSTICS.msg_type, msg_defs.DIAGNOSTICS.name,
                             on_diagnostics, qos(msg_defs.DIAGNOSTICS))
    for topic, callback in ((msg_defs.SECTION_STATES, on_state),
                            (msg_defs.CONSOLE_COUNTERS, on_counters)):
        node.create_subscription(topic.msg_type, f'/{namespace}/{topic.name}', callback,
                                 qos(topic))
    open(ready, 'w').close()

    def stop(*_):
        raise KeyboardInterrupt
    signal.signal(signal.SIGTERM, stop)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    with open(out, 'w') as f:
        json.dump(s, f, indent=1)


def launch(arguments):
    """Run the installed field_sim.launch.py with ``arguments`` (``name:=value``) through
    LaunchService; return its exit code."""
    from ament_index_python.packages import get_package_share_directory
    from launch import LaunchDescription, LaunchService
    from launch.actions import IncludeLaunchDescription
    from launch.launch_description_sources import PythonLaunchDescriptionSource
    path = os.path.join(get_package_share_directory(PACKAGE), 'launch', LAUNCH_FILE)
    service = LaunchService(argv=arguments)
    service.include_launch_description(LaunchDescription([IncludeLaunchDescription(
        PythonLaunchDescriptionSource(path),
        launch_arguments=[tuple(a.split(':=', 1)) for a in arguments])]))
    return service.run()


def build(directory):
    """``colcon build`` this checkout into ``directory``; return the environment that
    sourcing its ``install/setup.bash`` gives (the package's prefix on AMENT_PREFIX_PATH,
    its site-packages on PYTHONPATH)."""
    colcon = shutil.which('colcon', path=os.path.dirname(sys.executable))
    if not colcon:
        raise SystemExit('colcon is installed with requirements-dev.txt')
    directory = os.path.abspath(directory)
    os.makedirs(directory, exist_ok=True)
    subprocess.run([colcon, '--log-base', os.path.join(directory, 'log'), 'build', '--paths',
                    REPO, '--build-base', os.path.join(directory, 'build'), '--install-base',
                    os.path.join(directory, 'install')], cwd=directory, check=True)
    prefix = os.path.join(directory, 'install', PACKAGE)
    site = os.path.join(prefix, 'lib', f'python{sys.version_info[0]}.{sys.version_info[1]}',
                        'site-packages')
    env = dict(os.environ)
    for name, path in (('AMENT_PREFIX_PATH', prefix), ('PYTHONPATH', site)):
        env[name] = os.pathsep.join(p for p in (path, env.get(name)) if p)
    return env


def run_once(arguments, domain, work, env=None):
    """One watched launch on ``domain`` (in ``env``, default this process's): (the launch's
    :func:`run_figures` and exit code, its log). The watcher and the launch run this file
    from ``work``, so they import the installed package, not this checkout."""
    env = dict(env or os.environ, ROS_DOMAIN_ID=str(domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    out, ready = os.path.join(work, f'watch_{domain}.json'), os.path.join(work, f'ready_{domain}')
    for path in (out, ready):
        if os.path.exists(path):
            os.remove(path)
    watcher = subprocess.Popen([sys.executable, __file__, '--watch', NAMESPACE, out, ready],
                               env=env, cwd=work)
    try:
        while not os.path.exists(ready):
            if watcher.poll() is not None:
                raise RuntimeError(f'the watcher exited with code {watcher.returncode}')
            time.sleep(0.1)
        t0 = time.monotonic()
        proc = subprocess.run([sys.executable, __file__, '--launch', *arguments], env=env,
                              cwd=work, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True)
        wall = time.monotonic() - t0
        time.sleep(2.0)         # the last statuses on their way
    finally:
        watcher.send_signal(signal.SIGINT)
        watcher.wait(timeout=30)
    with open(out) as f:
        summary = json.load(f)
    summary['wall_s'] = wall
    figures = run_figures(summary)
    figures.update(launch_rc=proc.returncode, clean=proc.stdout.count(CLEAN),
                   tracebacks=proc.stdout.count(TRACEBACK), warnings=summary['warnings'],
                   load=os.getloadavg()[0])
    return figures, proc.stdout


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--runs', type=int, default=3, help='runs per row')
    parser.add_argument('--rows', default=','.join(ROWS), help=f'of {", ".join(ROWS)}')
    parser.add_argument('--json', help='write every run\'s figures here')
    parser.add_argument('--build', metavar='DIR',
                        help='colcon build this checkout into DIR and launch from there')
    parser.add_argument('--watch', nargs=3, metavar=('NS', 'OUT', 'READY'),
                        help=argparse.SUPPRESS)
    parser.add_argument('--launch', nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.watch:
        return watch(*args.watch)
    if args.launch is not None:
        return launch(args.launch)
    rows = args.rows.split(',')
    unknown = set(rows) - set(ROWS)
    if unknown:
        parser.error(f'unknown rows {sorted(unknown)}')
    env = build(args.build) if args.build else None
    results = {}
    with tempfile.TemporaryDirectory(prefix='field_launch_') as work:
        field = os.path.join(work, 'field.geojson')
        with open(field, 'w') as f:
            json.dump(SMALL_FIELD, f)
        k = 0
        for row in rows:
            arguments = [a.format(field=field) for a in ROWS[row]]
            runs = []
            for _ in range(args.runs):
                domain = DOMAINS[(os.getpid() + k) % len(DOMAINS)]
                k += 1
                figures, log = run_once(arguments, domain, work, env)
                runs.append(figures)
                print(row, json.dumps({key: v for key, v in figures.items()
                                       if key != 'warnings'}), flush=True)
                if figures['launch_rc'] != 0 or figures['tracebacks']:
                    print(log, file=sys.stderr)
            results[row] = runs
            shown = [a.replace(field, '<the small field>') for a in arguments]
            print(table_row(shown, runs), flush=True)
            print(checks(runs), flush=True)
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(results, f, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
