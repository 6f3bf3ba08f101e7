"""The Foxglove Studio layout of the two loops, ``config/foxglove_layout.json``, from msg_defs.

``python -m sprayer_sim.harness.foxglove --write`` (part of ``make docs``) writes it;
``--check`` exits 1 when it is out of date. Plots on the recorded time (log time): the flow
setpoint, measurement and true flow, the flow valve command; the boom height setpoint,
reading and true height, the cylinder, the servo-valve command; and the diagnostics.
"""

import argparse
import json
import os
import sys

import msg_defs

#: The layout file, relative to the repository.
LAYOUT_FILE = os.path.join('config', 'foxglove_layout.json')


def topic_path(topic, field):
    """A Foxglove message path: the topic's root-namespace name and ``field``."""
    name = topic.name if topic.name.startswith('/') else '/' + topic.name
    return f'{name}.{field}'


def _plot(title, series):
    return {
        'title': title, 'foxglovePanelTitle': title,
        'paths': [{'value': topic_path(topic, field), 'label': label, 'enabled': True,
                   'timestampMethod': 'receiveTime'} for topic, field, label in series],
        'showXAxisLabels': True, 'showYAxisLabels': True, 'showLegend': True,
        'legendDisplay': 'floating', 'showPlotValuesInLegend': False, 'isSynced': True,
        'xAxisVal': 'timestamp', 'sidebarDimension': 240,
    }


#: (panel id, config) of every plot, by column.
PLOTS = {
    'flow': (
        ('Plot!flow', _plot('Flow [m^3/s]', (
            (msg_defs.FLOW_SETPOINT, 'data', 'setpoint'),
            (msg_defs.FLOW_MEASURED, 'velocity[0]', 'measured'),
            (msg_defs.FLOW_TRUE, 'velocity[0]', 'true (simulation)')))),
        ('Plot!flow_valve', _plot('Flow valve command [duty, -1..1]', (
            (msg_defs.FLOW_VALVE_COMMAND, 'effort[0]', 'valve command'),))),
    ),
    'boom': (
        ('Plot!boom_height', _plot('Boom height [m]', (
            (msg_defs.BOOM_HEIGHT_SETPOINT, 'data', 'setpoint'),
            (msg_defs.BOOM_HEIGHT, 'range', 'ultrasonic reading'),
            (msg_defs.BOOM_TRUE_HEIGHT, 'position[0]', 'true (simulation)')))),
        ('Plot!boom_cylinder', _plot('Boom cylinder position [m]', (
            (msg_defs.BOOM_CYLINDER, 'position[0]', 'cylinder'),))),
        ('Plot!boom_valve', _plot('Boom servo-valve command [V]', (
            (msg_defs.BOOM_VALVE_COMMAND, 'effort[0]', 'valve command'),))),
    ),
}
DIAGNOSTICS = (
    ('DiagnosticSummary!diagnostics', {
        'foxglovePanelTitle': 'Diagnostics', 'topicToRender': msg_defs.DIAGNOSTICS.name,
        'minLevel': 0, 'pinnedIds': [], 'hardwareIdFilter': '', 'sortByLevel': True}),
    ('DiagnosticStatusPanel!diagnostics', {
        'foxglovePanelTitle': 'Diagnostic detail', 'topicToRender': msg_defs.DIAGNOSTICS.name,
        'collapsedSections': [], 'selectedHardwareId': '', 'selectedName': ''}),
)


def _column(ids):
    """A mosaic column of panel ids, each getting an equal share."""
    if len(ids) == 1:
        return ids[0]
    return {'first': ids[0], 'second': _column(ids[1:]), 'direction': 'column',
            'splitPercentage': round(100.0 / len(ids), 2)}


def layout():
    """The layout as a dict (Foxglove's exported-layout format)."""
    columns = [[pid for pid, _ in PLOTS['flow']], [pid for pid, _ in PLOTS['boom']],
               [pid for pid, _ in DIAGNOSTICS]]
    tree = {'first': _column(columns[0]),
            'second': {'first': _column(columns[1]), 'second': _column(columns[2]),
                       'direction': 'row', 'splitPercentage': 62.0},
            'direction': 'row', 'splitPercentage': 38.0}
    config = dict(PLOTS['flow'] + PLOTS['boom'] + DIAGNOSTICS)
    return {'configById': config, 'globalVariables': {}, 'userNodes': {},
            'playbackConfig': {'speed': 1.0}, 'layout': tree}


def text():
    """The layout file's content."""
    return json.dumps(layout(), indent=2) + '\n'


def main(argv=None):
    p = argparse.ArgumentParser(prog='python -m sprayer_sim.harness.foxglove',
                                description=__doc__)
    p.add_argument('--root', default='.', help='the repository (default: .)')
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument('--write', action='store_true')
    g.add_argument('--check', action='store_true')
    args = p.parse_args(argv)
    path = os.path.join(args.root, LAYOUT_FILE)
    if args.check:
        current = None
        if os.path.exists(path):
            with open(path) as f:
                current = f.read()
        if current != text():
            print(f'out of date: {path} (run `make docs`)', file=sys.stderr)
            return 1
        return 0
    with open(path, 'w') as f:
        f.write(text())
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
