"""Shared test set-up: DDS discovery stays on this host; paths of the repository."""

import os
from pathlib import Path
import weakref

import pytest

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
# One OpenBLAS thread, here and in the processes the tests start (set before numpy loads).
# With two, on a 2-core machine that is busy elsewhere, a thread waits for the other one
# and a large solve or SVD (an N2 = 1000 design) costs 2-4 times the CPU and wall time; the
# tests' other matrices are too small for OpenBLAS to split across threads anyway.
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
# Under pytest-xdist (`pytest -n 2`) each worker, and every process it starts, takes its
# DDS domains from a share of its own (pick_domain_id): the graphs of two workers never meet.
if 'PYTEST_XDIST_WORKER' in os.environ:
    os.environ.setdefault('SPRAYER_DOMAIN_SHARE', '{}/{}'.format(
        int(os.environ['PYTEST_XDIST_WORKER'].lstrip('gw')),
        os.environ['PYTEST_XDIST_WORKER_COUNT']))

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='session')
def repo():
    return REPO


@pytest.fixture(scope='session')
def boom_crossing():
    """Seed 001's 10 s contour crossing through the boom node graph with every default
    (eq 4.2's PID, the pendulum boom, the ultrasonic sensor's seeded noise): deterministic
    on simulated time, so run once for the tests that only read it."""
    from sprayer_sim.harness.boom_graph import run_boom_graph
    return run_boom_graph(duration_s=10.0)


@pytest.fixture(scope='session')
def standard_pass():
    """``standard_pass(sprayer, controller)``: the standard pass of ``sprayer`` with
    ``controller`` through the ROS-free loop (``rate_loop.run_field_pass`` with its
    defaults, flowmeter noise seed 0), run once for the tests that only read it:
    (PassResult, the plant's samples in order (every ``SprayerPlant.step``), the rate
    supervisor, its tank filled with 1000 l before the start: the console counts it down;
    filled or not, the loop's trace, alarms and figures are the same)."""
    from sprayer_sim.loops import rate_loop
    from sprayer_sim.plants.sprayer import SprayerPlant
    runs = {}

    def run(sprayer, controller):
        if (sprayer, controller) not in runs:
            samples, made = [], []

            class Recording(SprayerPlant):
                def step(self, duty_pct):
                    samples.append(super().step(duty_pct))
                    return samples[-1]

            def make_supervisor(*args, **kwargs):
                made.append(make(*args, **kwargs))
                made[-1].console.counters.fill(1000.0)
                return made[-1]
            make = rate_loop.make_supervisor
            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(rate_loop, 'SprayerPlant', Recording)
                mp.setattr(rate_loop, 'make_supervisor', make_supervisor)
                result = rate_loop.run_field_pass(sprayer, controller)
            (supervisor,) = made
            runs[sprayer, controller] = result, samples, supervisor
        return runs[sprayer, controller]
    return run


# A node the garbage collector finalises after its context's shutdown, never destroyed, can
# make Fast DDS spin for ever destroying the participant (seen once: the whole suite hung).
# Every node the tests make is watched; one finalised that way fails the test that is running.
_FINALISED_UNDESTROYED = []


def _watch_node_destruction():
    from rclpy.node import Node
    init, destroy = Node.__init__, Node.destroy_node

    def watched_init(self, *args, **kwargs):
        self._watch = watch = {'destroyed': False, 'name': args[0] if args else
                               kwargs.get('node_name'), 'cls': type(self).__name__}
        context = kwargs.get('context')
        if context is None:
            from rclpy.utilities import get_default_context
            context = get_default_context()

        def finalised(context=context, watch=watch):
            if not watch['destroyed'] and not context.ok():
                _FINALISED_UNDESTROYED.append(f"{watch['cls']} '{watch['name']}'")
        weakref.finalize(self, finalised)
        try:
            init(self, *args, **kwargs)
        except BaseException:
            # rclpy never made the node (a context shut down, a bad name): nothing to destroy.
            if getattr(self, '_Node__node', None) is None:
                watch['destroyed'] = True
            raise

    def watched_destroy(self):
        self._watch['destroyed'] = True
        return destroy(self)
    Node.__init__, Node.destroy_node = watched_init, watched_destroy


_watch_node_destruction()


@pytest.fixture(autouse=True)
def _no_node_left_to_the_collector():
    yield
    if _FINALISED_UNDESTROYED:
        left = ', '.join(_FINALISED_UNDESTROYED)
        _FINALISED_UNDESTROYED.clear()
        pytest.fail(f'nodes finalised by the garbage collector after their context shut down, '
                    f'never destroyed (by this test or one before it): {left}')
