"""Figure 6: wall time of the test suite, and of ``make test`` from a fresh clone.

The suite is run by ``make test`` (two pytest-xdist workers) in the current tree and
venv. The fresh-clone figure (``--fresh-clone``) clones the committed tree into a
temporary directory and times ``make test`` there: creating the venv, installing the
pinned requirements from the package registry (or its cache) and running the suite, which
is what CI does on a clean machine.
"""

from pathlib import Path
import re
import subprocess
import tempfile
import time

from bench.report import Goal, table

REPO = Path(__file__).resolve().parents[1]
SUITE_GOAL_S = 120.0
FRESH_GOAL_S = 300.0


def closing_line(output):
    """pytest's closing line (``N passed ... in T s``) in ``output``, or ''."""
    lines = [ln.strip('= ') for ln in output.splitlines() if re.search(r'\d+ (passed|failed)', ln)]
    return lines[-1] if lines else ''


def time_suite():
    """(wall [s], closing line, exit code) of the test suite of this tree."""
    t0 = time.perf_counter()
    proc = subprocess.run(['make', 'test'], cwd=str(REPO), capture_output=True, text=True)
    return time.perf_counter() - t0, closing_line(proc.stdout), proc.returncode


def time_fresh_clone():
    """(wall [s] of ``make test`` in a fresh clone of HEAD, closing line, exit code)."""
    with tempfile.TemporaryDirectory(prefix='sprayer-fresh-') as tmp:
        clone = Path(tmp) / 'r'
        subprocess.run(['git', 'clone', '--quiet', str(REPO), str(clone)], check=True)
        t0 = time.perf_counter()
        proc = subprocess.run(['make', 'test'], cwd=str(clone), capture_output=True,
                              text=True)
        return time.perf_counter() - t0, closing_line(proc.stdout), proc.returncode


def run(fresh_clone=False, log=print):
    """Measure figure 6; return ``(text, goals, data)``."""
    wall, line, code = time_suite()
    rows = [('test suite of this tree (make test)', wall, SUITE_GOAL_S, line or '-')]
    goals = [Goal('6 test suite wall time', wall if code == 0 else float('nan'), SUITE_GOAL_S,
                  's', note=line if code == 0 else f'pytest exit {code}')]
    data = {'suite_s': wall, 'suite': line, 'suite_exit': code}
    if fresh_clone:
        f_wall, f_line, f_code = time_fresh_clone()
        rows.append(('make test in a fresh clone (venv + install + suite)', f_wall,
                     FRESH_GOAL_S, f_line or '-'))
        goals.append(Goal('6 fresh clone: make test', f_wall if f_code == 0 else float('nan'),
                          FRESH_GOAL_S, 's', note=f_line if f_code == 0 else f'exit {f_code}'))
        data.update({'fresh_s': f_wall, 'fresh': f_line, 'fresh_exit': f_code})
    text = '\n'.join(['6. Test suite wall time' + ('' if fresh_clone else
                                                   ' (fresh clone: make bench-fresh)'),
                      table([['run', 'wall', 'goal', 'pytest'], ['', 's', 's', '']], rows,
                            digits=[0, 1, 0, 0])])
    log(text)
    return text, goals, data
