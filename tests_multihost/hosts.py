"""Node and probe processes started inside the namespaces of a :class:`~tests_multihost.netns.
Topology`, with bounded waits and a clean stop."""

import json
import os
from pathlib import Path
import select
import signal
import subprocess
import sys
import time

REPO = Path(__file__).resolve().parents[1]
#: One DDS domain for every run: the namespaces keep runs apart.
DOMAIN_ID = 23


def dds_env(transports=None):
    """The environment of every process: multicast discovery on the host's subnet (the
    bridge), no static peers; Fast DDS's own transports (shared memory and UDPv4), or only
    ``transports`` (FASTDDS_BUILTIN_TRANSPORTS, e.g. 'UDPv4': as between two machines)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_AUTOMATIC_DISCOVERY_RANGE='SUBNET',
               PYTHONUNBUFFERED='1', RMW_IMPLEMENTATION='rmw_fastrtps_cpp')
    for name in ('ROS_STATIC_PEERS', 'ROS_LOCALHOST_ONLY', 'FASTRTPS_DEFAULT_PROFILES_FILE',
                 'FASTDDS_BUILTIN_TRANSPORTS'):
        env.pop(name, None)
    if transports:
        env['FASTDDS_BUILTIN_TRANSPORTS'] = transports
    return env


class Hosts:
    """Processes on the hosts of ``topology``; logs and probe files go to ``workdir``.
    Hosts on a bridge talk UDPv4 only; a host alone uses Fast DDS's defaults.

    Use as a context manager: on exit every process still running gets SIGINT, then
    SIGKILL after ``stop_timeout_s``.
    """

    def __init__(self, topology, workdir, env=None, stop_timeout_s=10.0):
        self.topology = topology
        self.workdir = Path(workdir)
        self.env = dds_env('UDPv4' if topology.bridge else None) if env is None else env
        self.stop_timeout_s = stop_timeout_s
        self.nodes = {}
        self.probes = {}
        self._said = {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        _stop_all([p for p, _ in list(self.probes.values()) + list(self.nodes.values())],
                  self.stop_timeout_s)

    def _popen(self, host, args, log_path, stdout=None):
        with open(log_path, 'w') as log:
            return subprocess.Popen(self.topology.command(host, [sys.executable, *args]),
                                    env=self.env, cwd=REPO, stdout=stdout or log, stderr=log)

    def node(self, host, module, params_files=(), **params):
        """Start ``python -m module --ros-args --params-file f ... -p k:=v ...`` on
        ``host`` (parameter files relative to the repository)."""
        name = module.rsplit('.', 1)[-1]
        args = ['-m', module, '--ros-args']
        for f in params_files:
            args += ['--params-file', str(REPO / f)]
        for k, v in params.items():
            args += ['-p', f'{k}:={_param(v)}']
        log_path = self.workdir / f'{host}-{name}.log'
        self.nodes[name] = (self._popen(host, args, log_path), log_path)
        return self.nodes[name][0]

    def probe(self, host, record=(), publish=None, ready=(), done=''):
        """Start a :mod:`~tests_multihost.probe` on ``host``; its name is the host's."""
        out = self.workdir / f'probe-{host}.json'
        args = ['-m', 'tests_multihost.probe', '--name', f'probe_{host}', '--out', str(out),
                '--record', ','.join(record), '--ready', ','.join(ready), '--done', done,
                '--publish', ','.join(f'{k}={v!r}' for k, v in (publish or {}).items())]
        proc = self._popen(host, args, self.workdir / f'probe-{host}.log', subprocess.PIPE)
        self.probes[host] = (proc, out)
        self._said[host] = [b'', set()]
        return proc

    def check_running(self):
        """Raise with the output of the first process that ended."""
        for name, (proc, log_path) in self.nodes.items():
            if proc.poll() is not None:
                raise RuntimeError(f'{name} ended ({proc.returncode}):\n{log_path.read_text()}')
        for host, (proc, _) in self.probes.items():
            if proc.poll() is not None:
                log = (self.workdir / f'probe-{host}.log').read_text()
                raise RuntimeError(f'probe on {host} ended ({proc.returncode}):\n{log}')

    def wait(self, seconds):
        """Sleep ``seconds``, checking every 0.1 s that every process still runs."""
        end = time.monotonic() + seconds
        while True:
            self.check_running()
            left = end - time.monotonic()
            if left <= 0:
                return
            time.sleep(min(0.1, left))

    def wait_for(self, word='ready', hosts=None, timeout_s=45.0):
        """Wait until the probes on ``hosts`` (default: all) printed ``word``; raise after
        ``timeout_s``."""
        hosts = list(self.probes) if hosts is None else hosts
        end = time.monotonic() + timeout_s
        while True:
            pending = [h for h in hosts if word not in self._said[h][1]]
            if not pending:
                return
            self.check_running()
            left = end - time.monotonic()
            if left <= 0:
                raise TimeoutError(f'probes on {pending} did not say {word!r} within '
                                   f'{timeout_s} s')
            fds = {self.probes[h][0].stdout.fileno(): h for h in pending}
            readable, _, _ = select.select(list(fds), [], [], min(0.2, left))
            for fd in readable:
                said = self._said[fds[fd]]
                said[0] += os.read(fd, 4096)
                *lines, said[0] = said[0].split(b'\n')
                said[1].update(line.decode().strip() for line in lines)

    def run_with_outage(self, topo, events, normal_s, outage_s, recovery_s, cut=True):
        """Wait for the probes, run ``normal_s``, then (``cut``) pull the plant host's cable
        for ``outage_s`` and run ``recovery_s`` more; record the instants (time_ns) in
        ``events``: ready, down, and with a cut, cut and up. Returns :meth:`collect`."""
        self.wait_for('ready')
        events['ready'] = time.time_ns()
        self.wait(normal_s)
        events['down'] = time.time_ns()
        if cut:
            topo.set_link('plant', False)
            events['cut'] = time.time_ns()
            try:
                self.wait(outage_s)
            finally:
                events['up'] = time.time_ns()
                topo.set_link('plant', True)
            self.wait(recovery_s)
        return self.collect()

    def collect(self):
        """Stop the probes and return what each recorded, by host."""
        _stop_all([p for p, _ in self.probes.values()], self.stop_timeout_s, signal.SIGTERM)
        return {host: json.loads(out.read_text()) for host, (_, out) in self.probes.items()}

    def stop_nodes(self):
        """Stop every node with SIGINT; return {name: (exit code, output)}."""
        _stop_all([p for p, _ in self.nodes.values()], self.stop_timeout_s)
        return {name: (proc.returncode, log_path.read_text())
                for name, (proc, log_path) in self.nodes.items()}


class CpuLoad:
    """The machine's CPU use while the block runs, in busy cores (from /proc/stat)."""

    def __enter__(self):
        self._start = _jiffies()
        return self

    def __exit__(self, *exc):
        busy0, total0 = self._start
        busy1, total1 = _jiffies()
        self.busy_cores = (busy1 - busy0) / max(1, total1 - total0) * os.cpu_count()


def _jiffies():
    with open('/proc/stat') as f:
        fields = [int(v) for v in f.readline().split()[1:]]
    idle = fields[3] + fields[4]
    return sum(fields) - idle, sum(fields)


def _param(value):
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(_param(v) for v in value) + ']'
    return str(value)


def _stop_all(procs, timeout_s, sig=signal.SIGINT):
    """Send ``sig`` to every process still running, wait up to ``timeout_s`` for all of
    them, then kill the rest."""
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(sig)
    end = time.monotonic() + timeout_s
    for proc in procs:
        try:
            proc.wait(max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()
