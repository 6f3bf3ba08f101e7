"""The whole field through the node graph on simulated time, in one process: what
``launch/field_sim.launch.py`` starts (field_drive, section_controller, rate_controller,
sprayer_plant, sim_clock; :mod:`sprayer_sim.harness.field_graph`), over real DDS topics.

Prints the run's figures (``--json``: as JSON): the simulated and wall time, the clock's
ticks and lock-step messages missed; the section controller's coverage (``overlap_pct``,
``skip_pct`` and ``outside_pct`` of the field's area, from its raster); the liquid the
plant's nozzles passed and what the rate controller counted from the flowmeter (console),
and the area it counted sprayed.

``python -m sprayer_sim.demos.field_graph [--field demo|FILE] [--sprayer seed_rig|field_24m]
[--speed-kmh V] [--section-period-s T] [--json]`` (``T``: the section controller's and the
pose's period, by default the node's, 0.1 s)
"""

import argparse
import json

from sprayer_sim.harness.field_graph import run_field_graph
from sprayer_sim.loops.field_run import SECTION_PERIOD_S


def main(argv=None):
    p = argparse.ArgumentParser(prog='python -m sprayer_sim.demos.field_graph',
                                description=__doc__.split('\n\n')[0])
    p.add_argument('--field', default='demo', help="'demo' or a boundary file")
    p.add_argument('--sprayer', default='seed_rig')
    p.add_argument('--speed-kmh', type=float, default=12.0)
    p.add_argument('--section-period-s', type=float, default=SECTION_PERIOD_S,
                   help='the section controller\'s and the pose\'s period [s] (default: the '
                   'node\'s); the sprayer\'s sample time must be a multiple of it')
    p.add_argument('--json', action='store_true')
    a = p.parse_args(argv)
    fig = run_field_graph(a.field, a.sprayer, a.speed_kmh, wall_timeout_s=600.0,
                          section_period_s=a.section_period_s).figures()
    if a.json:
        print(json.dumps(fig))
    else:
        print(f'field graph: {a.field}, {a.sprayer} at {a.speed_kmh} km/h')
        for key, value in fig.items():
            print(f'  {key:17s} {value}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
