"""Hosts as Linux network namespaces: each with its own loopback and one veth into a bridge.

A :class:`Topology` makes namespaces ``sp-<host>-<tag>`` (``tag`` the test process id, so
two runs never share one), each with ``eth0`` at ``10.23.0.<2 + i>/24`` plugged into a
bridge ``br0`` in the namespace ``sp-br-<tag>`` through the veth end ``p-<host>``. Every
address lives inside the namespaces; nothing is added to the machine's own network. Without
``bridge`` it makes the hosts alone (loopback only): one host for the peer runs.
"""

import os
import re
import shutil
import signal
import subprocess

SUBNET = '10.23.0'
_NAME = re.compile(r'^sp-[a-z]+-(\d+)$')


def _ip(*args, check=True):
    proc = subprocess.run(['ip', *args], capture_output=True, text=True, timeout=10)
    if check and proc.returncode != 0:
        raise OSError(f'ip {" ".join(args)}: {proc.stderr.strip() or proc.returncode}')
    return proc


def namespaces():
    """The names of the machine's network namespaces."""
    return [line.split()[0] for line in _ip('netns', 'list').stdout.splitlines() if line]


def remove_leftovers():
    """Delete namespaces of this module's pattern whose test process is gone (a run that
    was killed before its clean-up), ending the processes it had started in them."""
    for name in namespaces():
        m = _NAME.match(name)
        if m and not os.path.exists(f'/proc/{m.group(1)}'):
            for pid in _ip('netns', 'pids', name, check=False).stdout.split():
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except ProcessLookupError:
                    pass
            _ip('netns', 'del', name, check=False)


def why_not():
    """Why namespaces cannot be made here, or None when they can."""
    if os.geteuid() != 0:
        return 'network namespaces need root (run as root)'
    if shutil.which('ip') is None:
        return 'no `ip` command (install iproute2)'
    probe = f'sp-check-{os.getpid()}'
    try:
        _ip('netns', 'add', probe)
        _ip('-n', probe, 'link', 'set', 'lo', 'up')
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f'cannot make a network namespace: {exc}'
    finally:
        _ip('netns', 'del', probe, check=False)
    return None


class Topology:
    """Hosts ``hosts`` (short names) as namespaces, on a bridge when ``bridge``.

    Use as a context manager: everything is removed on exit, whatever happened.
    """

    def __init__(self, hosts, bridge=True, tag=None):
        self.tag = os.getpid() if tag is None else tag
        self.hosts = tuple(hosts)
        self.bridge = f'sp-br-{self.tag}' if bridge else None
        self.address = {h: f'{SUBNET}.{2 + i}' for i, h in enumerate(self.hosts)} \
            if bridge else {}

    def ns(self, host):
        """The namespace of ``host``."""
        return f'sp-{host}-{self.tag}'

    def __enter__(self):
        try:
            self.create()
        except BaseException:
            self.destroy()
            raise
        return self

    def __exit__(self, *exc):
        self.destroy()

    def create(self):
        remove_leftovers()
        for name in [self.bridge] * bool(self.bridge) + [self.ns(h) for h in self.hosts]:
            _ip('netns', 'add', name)
            _ip('-n', name, 'link', 'set', 'lo', 'up')
        if not self.bridge:
            return
        _ip('-n', self.bridge, 'link', 'add', 'br0', 'type', 'bridge')
        _ip('-n', self.bridge, 'link', 'set', 'br0', 'up')
        for host in self.hosts:
            port = f'p-{host}'
            _ip('-n', self.bridge, 'link', 'add', port, 'type', 'veth', 'peer', 'name', 'eth0',
                'netns', self.ns(host))
            _ip('-n', self.bridge, 'link', 'set', port, 'master', 'br0')
            _ip('-n', self.bridge, 'link', 'set', port, 'up')
            _ip('-n', self.ns(host), 'addr', 'add', f'{self.address[host]}/24', 'dev', 'eth0')
            _ip('-n', self.ns(host), 'link', 'set', 'eth0', 'up')

    def set_link(self, host, up):
        """Plug (``up``) or unplug ``host``'s cable at the bridge: its port goes up or down,
        the host's own eth0 loses its carrier and keeps its address."""
        _ip('-n', self.bridge, 'link', 'set', f'p-{host}', 'up' if up else 'down')

    def command(self, host, args):
        """``args`` run inside ``host``'s namespace."""
        return ['ip', 'netns', 'exec', self.ns(host), *args]

    def destroy(self):
        """Remove the namespaces (and with them the veths and the bridge)."""
        existing = set(namespaces())
        for name in [self.ns(h) for h in self.hosts] + [self.bridge] * bool(self.bridge):
            if name in existing:
                _ip('netns', 'del', name, check=False)
