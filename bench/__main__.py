"""``make bench``: measure every figure of issue 6 against its peer, print the tables and
the goals, exit 1 when a goal is missed.

``python -m bench [--only qp,explicit,pso,graph,suite] [--fresh-clone] [--json PATH]``
"""

import argparse
import json
import os
import platform
import sys
import time

from bench import explicit_bench, graph_bench, pso_bench, qp_bench, suite_bench
from bench.report import exit_code, goal_table

SECTIONS = {'qp': qp_bench.run, 'explicit': explicit_bench.run, 'pso': pso_bench.run,
            'graph': graph_bench.run, 'suite': suite_bench.run}


def main(argv=None):
    p = argparse.ArgumentParser(prog='python -m bench', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--only', default=','.join(SECTIONS),
                   help=f'comma-separated sections (default all: {",".join(SECTIONS)})')
    p.add_argument('--fresh-clone', action='store_true',
                   help='also time `make test` in a fresh clone of HEAD (about 3 min)')
    p.add_argument('--json', default='out/bench.json', help='write every figure here')
    args = p.parse_args(argv)
    sections = [s.strip() for s in args.only.split(',') if s.strip()]
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown:
        p.error(f'unknown sections {unknown}; choose from {sorted(SECTIONS)}')
    load = os.getloadavg()
    print(f'{platform.node()}: {os.cpu_count()} cores, Python {platform.python_version()}, '
          f'load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} at start\n', flush=True)
    goals, data = [], {'started': time.strftime('%Y-%m-%d %H:%M:%S'), 'cores': os.cpu_count(),
                       'load_start': load}
    t0 = time.perf_counter()
    for name in sections:
        kwargs = {'fresh_clone': True} if name == 'suite' and args.fresh_clone else {}
        _, g, d = SECTIONS[name](**kwargs)
        print(flush=True)
        goals += g
        data[name] = d
    data['wall_s'] = time.perf_counter() - t0
    data['load_end'] = os.getloadavg()
    data['goals'] = [dict(name=g.name, value=g.value, limit=g.limit, unit=g.unit, kind=g.kind,
                          met=g.met, note=g.note) for g in goals]
    print(goal_table(goals))
    print(f'\n{sum(g.met for g in goals)} of {len(goals)} goals met; bench wall time '
          f'{data["wall_s"]:.0f} s; load average {data["load_end"][0]:.2f} at the end')
    if args.json:
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, 'w') as fh:
            json.dump(data, fh, indent=1, default=float)
    return exit_code(goals)


if __name__ == '__main__':
    sys.exit(main())
