"""Set-up of the multi-host tests: skip where namespaces cannot be made, collect figures.

Each test adds its figures with ``figures.add(run, {name: value})``; the session prints
them at the end and writes them to ``out/multihost.json``.
"""

import json
from pathlib import Path
import signal

import pytest

from tests_multihost import netns

REPO = Path(__file__).resolve().parents[1]
_FIGURES = {}


def _stop_on_sigterm(signum, frame):
    raise KeyboardInterrupt('SIGTERM')


@pytest.fixture(autouse=True, scope='session')
def _namespaces_possible():
    reason = netns.why_not()
    if reason:
        pytest.skip(f'multi-host tests skipped: {reason}')
    # A SIGTERM (a CI timeout, `kill`) unwinds like Ctrl-C: processes stopped, namespaces
    # removed.
    previous = signal.signal(signal.SIGTERM, _stop_on_sigterm)
    yield
    signal.signal(signal.SIGTERM, previous)


class Figures:
    """The figures of the session by run name."""

    def add(self, run, values):
        _FIGURES.setdefault(run, {}).update(values)


@pytest.fixture(scope='session')
def figures():
    return Figures()


def _text(v):
    return f'{v:.4g}' if isinstance(v, float) else str(v)


def pytest_terminal_summary(terminalreporter):
    if not _FIGURES:
        return
    out = REPO / 'out' / 'multihost.json'
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(_FIGURES, indent=1, sort_keys=True))
    write = terminalreporter.write_line
    terminalreporter.section('multi-host figures')
    for run, values in _FIGURES.items():
        write(f'{run}:')
        for k, v in values.items():
            write(f'    {k:<44} {_text(v)}')
    write(f'(also in {out.relative_to(REPO)})')
