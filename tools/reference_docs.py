"""Generate the reference tables (README.md's list of executables, docs/executables.md,
docs/ros.md, docs/parameters.md) and the parameter YAML files.

``python -m tools.reference_docs --write`` rewrites the blocks between
``<!-- BEGIN GENERATED: x -->`` and ``<!-- END GENERATED: x -->`` of :data:`DOCUMENTS` and
the files in ``config/``; ``--check`` exits 1 when any of them is out of date (the test
suite runs it), so the docs cannot drift from ``msg_defs`` and the parameter declarations.
"""

import argparse
import importlib
from importlib import metadata
import os
import re
import sys

import msg_defs
from sprayer_control.boom.controller import BOOM_CONTROLLER_PARAMS
from sprayer_control.common.params import defaults, format_value, markdown_table, node_params
from sprayer_control.flow.controller import FLOW_CONTROLLER_PARAMS
from sprayer_control.nodes.boom_controller import BoomControllerNode
from sprayer_control.nodes.flow_controller import FlowControllerNode
from sprayer_control.nodes.full_boom_controller import FullBoomControllerNode
from sprayer_control.nodes.rate_controller import RateControllerNode
from sprayer_control.nodes.section_controller import SectionControllerNode
from sprayer_sim.nodes.field_drive import FIELD_DRIVE_PARAMS
from sprayer_sim.nodes.field_pass import FIELD_PASS_PARAMS
from sprayer_sim.nodes.sprayer_plant import SPRAYER_PLANT_PARAMS
from sprayer_sim.nodes.sim_clock import SIM_CLOCK_PARAMS
from sprayer_sim.plants.boom import BOOM_PLANT_PARAMS
from sprayer_sim.plants.flow import FLOW_PLANT_PARAMS
from sprayer_sim.plants.full_boom_rig import FULL_BOOM_PLANT_PARAMS
from sprayer_sim.scenarios.schedule import SEED_FLOW_DURATION_S, SEED_FLOW_SETPOINT_LPM
from sprayer_sim.sensors.ultrasonic import ULTRASONIC_PARAMS

PACKAGE = 'sprayer_control'
#: Node executable -> (node name, its parameter specs: its own, then those every node has).
NODES = {exe: (node, node_params(specs)) for exe, (node, specs) in {
    'flow_controller': ('flow_controller', FlowControllerNode.declared_params()),
    'flow_plant': ('flow_plant', FLOW_PLANT_PARAMS),
    'rate_controller': ('rate_controller', RateControllerNode.declared_params()),
    'section_controller': ('section_controller', SectionControllerNode.declared_params()),
    'sprayer_plant': ('sprayer_plant', SPRAYER_PLANT_PARAMS),
    'field_pass': ('field_pass', FIELD_PASS_PARAMS),
    'field_drive': ('field_drive', FIELD_DRIVE_PARAMS),
    'boom_controller': ('boom_controller', BoomControllerNode.declared_params()),
    'boom_plant': ('boom_plant', BOOM_PLANT_PARAMS),
    'ultrasonic_sensor': ('ultrasonic_sensor', ULTRASONIC_PARAMS),
    'full_boom_controller': ('full_boom_controller', FullBoomControllerNode.declared_params()),
    'full_boom_plant': ('full_boom_plant', FULL_BOOM_PLANT_PARAMS),
    'sim_clock': ('sim_clock', SIM_CLOCK_PARAMS),
}.items()}


def executables():
    """[(name, module, first docstring line)] of the package's console scripts: the
    module's docstring, or the entry function's where a module serves several scripts."""
    eps = [ep for ep in metadata.distribution(PACKAGE).entry_points
           if ep.group == 'console_scripts']
    modules = [ep.value.split(':')[0] for ep in eps]
    out = []
    for ep, module in zip(eps, modules):
        obj = importlib.import_module(module)
        if modules.count(module) > 1:
            obj = getattr(obj, ep.value.split(':')[1])
        doc = (obj.__doc__ or '').strip().splitlines()[0]
        out.append((ep.name, module, doc))
    return sorted(out, key=lambda e: (e[0] not in NODES, e[0]))


def executables_table():
    lines = ['| executable | kind | what it is |', '| --- | --- | --- |']
    for name, _, doc in executables():
        kind = 'node' if name in NODES else 'command'
        doc = re.sub(r'^``[^`]+``(\s*\([^)]*\))?:\s*', '', doc)
        lines.append(f'| `{name}` | {kind} | {doc} |')
    return '\n'.join(lines)


def executable_names():
    """The README's short list: the nodes' and the commands' names, each line one kind."""
    names = [name for name, _, _ in executables()]
    nodes = [f'`{n}`' for n in names if n in NODES]
    commands = [f'`{n}`' for n in names if n not in NODES]
    return f'Nodes: {", ".join(nodes)}.\n\nCommands: {", ".join(commands)}.'


def topics_table():
    lines = ['| topic | type | QoS | unit | rate | value | description |',
             '| --- | --- | --- | --- | --- | --- | --- |']
    for t in msg_defs.TOPICS:
        q = t.qos
        qos = f'{q.reliability.name.lower()}, {q.durability.name.lower()}, depth {q.depth}'
        field = f'`{t.field}`' + (f' of `{t.joint}`' if t.joint else '')
        if t.joints:
            field += ' of ' + ', '.join(f'`{j}`' for j in t.joints)
        lines.append(f'| `{t.name}` | `{t.type_name}` | {qos} | {t.unit} | {t.rate} | '
                     f'{field} | {t.description} |')
    return '\n'.join(lines)


def services_table():
    lines = ['| service | type | node | description |', '| --- | --- | --- | --- |']
    for v in msg_defs.SERVICES:
        lines.append(f'| `{v.name}` | `{v.type_name}` | `{v.node}` | {v.description} |')
    return '\n'.join(lines)


def parameters_tables():
    parts = []
    for exe, (node, specs) in NODES.items():
        parts.append(f'**`{node}`** (`ros2 run {PACKAGE} {exe}`)\n\n' + markdown_table(specs))
    return '\n\n'.join(parts)


def node_key(node):
    """The parameter-file key of ``node`` that applies under any namespace."""
    return f'/**/{node}'


def _yaml_section(node, specs, values=None, extra=None):
    values = values or {}
    lines = [f'{node_key(node)}:', '  ros__parameters:']
    for key, value in (extra or {}).items():
        lines.append(f'    {key}: {value}')
    for s in specs:
        value = values.get(s.name, s.default)
        lines.append(f'    # {s.description}')
        # ROS parameter files cannot type an empty list: leave the (empty) default alone.
        prefix = '# ' if isinstance(value, (list, tuple)) and not value else ''
        lines.append(f'    {prefix}{s.name}: {format_value(value)}')
    return '\n'.join(lines)


#: sim_clock in the simulation files: the launch files end when it exits at duration_s.
LAUNCHED_CLOCK = {'exit_when_done': True}


def flow_yaml():
    """config/flow.yaml: the flow controller's defaults (seed 000 design)."""
    return ('# flow_controller parameters: seed 000\'s design (generated by '
            '`make docs` from the parameter declarations).\n'
            + _yaml_section('flow_controller', FlowControllerNode.declared_params()) + '\n')


def flow_sim_yaml():
    """config/flow_sim.yaml: plant and clock for seed 000's scenario on simulated time."""
    from sprayer_sim.harness.flow_graph import clock_params
    clock = clock_params(defaults(FLOW_CONTROLLER_PARAMS), defaults(FLOW_PLANT_PARAMS),
                         SEED_FLOW_SETPOINT_LPM, SEED_FLOW_DURATION_S)
    clock = {k: (tuple(v) if isinstance(v, list) else v) for k, v in clock.items()}
    clock.update(LAUNCHED_CLOCK)
    return ('# Seed 000\'s flow scenario on simulated time (generated by `make docs`). Use with\n'
            '# config/flow.yaml; see the README.\n'
            + f'{node_key("flow_controller")}:\n  ros__parameters:\n    use_sim_time: true\n'
            + _yaml_section('flow_plant', FLOW_PLANT_PARAMS, extra={'use_sim_time': 'true'})
            + '\n' + _yaml_section('sim_clock', SIM_CLOCK_PARAMS, clock,
                                   extra={'use_sim_time': 'false'}) + '\n')


def boom_yaml():
    """config/boom.yaml: the boom controller's defaults (seed 001 eq 4.2)."""
    return ('# boom_controller parameters: seed 001\'s cascade, eq 4.2 PID (generated by '
            '`make docs` from the parameter declarations).\n'
            + _yaml_section('boom_controller', BoomControllerNode.declared_params()) + '\n')


def boom_sim_yaml():
    """config/boom_sim.yaml: plant, sensor and clock for seed 001's contour crossing."""
    from sprayer_sim.harness.boom_graph import boom_clock_params
    clock = boom_clock_params(defaults(BOOM_CONTROLLER_PARAMS), defaults(BOOM_PLANT_PARAMS),
                              defaults(ULTRASONIC_PARAMS), 10.0)
    clock.update(LAUNCHED_CLOCK)
    sim = {'use_sim_time': 'true'}
    sections = [_yaml_section('boom_plant', BOOM_PLANT_PARAMS, extra=sim),
                _yaml_section('ultrasonic_sensor', ULTRASONIC_PARAMS, extra=sim),
                _yaml_section('sim_clock', SIM_CLOCK_PARAMS, clock,
                              extra={'use_sim_time': 'false'})]
    return ('# Seed 001\'s contour-ridge crossing (15 km/h, 30 deg) on simulated time (generated '
            'by\n# `make docs`). Use with config/boom.yaml; see the README.\n'
            f'{node_key("boom_controller")}:\n  ros__parameters:\n    use_sim_time: true\n'
            + '\n'.join(sections) + '\n')


def _full_boom_layout_yaml(layout, what):
    from sprayer_control.boom.layouts import layout_parameters
    return (f'# full_boom_controller parameters: {what},\n'
            '# seed 001\'s cascade on each loop, with the settings the field courses '
            f'measured for the\n# layout ({layout!r} in sprayer_control/boom/layouts.py; '
            'docs/boom-field-courses.md) over\n# the parameters\' defaults (generated by '
            '`make docs` from the parameter declarations).\n'
            + ('# With roll_sensing imu, set roll_gain_scale to its default, 0.05: with '
               'three sensors the\n# roll on the heights is off.\n'
               if layout == 'three' else '')
            + _yaml_section('full_boom_controller', FullBoomControllerNode.declared_params(),
                            layout_parameters(layout))
            + '\n')


def full_boom_yaml():
    """config/full_boom.yaml: the full-boom controller with three sensors."""
    return _full_boom_layout_yaml('three', 'three sensors (left tip, centre, right tip)')


def full_boom_five_yaml():
    """config/full_boom_five.yaml: the full-boom controller with five sensors."""
    return _full_boom_layout_yaml('five', 'five sensors (both tips, both wings\' middles, '
                                  'the centre)')


def full_boom_sim_yaml():
    """config/full_boom_sim.yaml: plant, sensors and clock of the full boom, flat and still."""
    from sprayer_sim.harness.full_boom_graph import full_boom_clock_params
    plant = defaults(FULL_BOOM_PLANT_PARAMS)
    sensors = [defaults(ULTRASONIC_PARAMS)] * len(plant['sensor_y_m'])
    clock = full_boom_clock_params(defaults(FullBoomControllerNode.declared_params()), plant,
                                   sensors, 10.0, {1.0: 0.8})
    clock = {k: (tuple(v) if isinstance(v, list) else v) for k, v in clock.items()}
    clock.update(LAUNCHED_CLOCK)
    sim = {'use_sim_time': 'true'}
    sections = [_yaml_section('full_boom_plant', FULL_BOOM_PLANT_PARAMS, extra=sim),
                _yaml_section('ultrasonic_sensor', ULTRASONIC_PARAMS, extra=sim),
                _yaml_section('sim_clock', SIM_CLOCK_PARAMS, clock,
                              extra={'use_sim_time': 'false'})]
    return ('# The full boom on simulated time, mount still over flat ground, a target step '
            'to 0.8 m at 1 s\n# (generated by `make docs`). Use with config/full_boom.yaml; '
            'each sensor node\n# (full_boom_sim.launch.py) adds its seed and frame id.\n'
            f'{node_key("full_boom_controller")}:\n  ros__parameters:\n    '
            'use_sim_time: true\n'
            + '\n'.join(sections) + '\n')


BLOCKS = {'executables': executables_table, 'executable_names': executable_names,
          'topics': topics_table,
          'services': services_table, 'parameters': parameters_tables}
#: Each document and the generated blocks it holds.
DOCUMENTS = {'README.md': ('executable_names',),
             os.path.join('docs', 'executables.md'): ('executables',),
             os.path.join('docs', 'ros.md'): ('topics', 'services'),
             os.path.join('docs', 'parameters.md'): ('parameters',)}
FILES = {os.path.join('config', 'flow.yaml'): flow_yaml,
         os.path.join('config', 'flow_sim.yaml'): flow_sim_yaml,
         os.path.join('config', 'boom.yaml'): boom_yaml,
         os.path.join('config', 'boom_sim.yaml'): boom_sim_yaml,
         os.path.join('config', 'full_boom.yaml'): full_boom_yaml,
         os.path.join('config', 'full_boom_five.yaml'): full_boom_five_yaml,
         os.path.join('config', 'full_boom_sim.yaml'): full_boom_sim_yaml}


def render(text, blocks):
    """``text`` with each of the generated ``blocks`` replaced by its current content."""
    for name in blocks:
        pattern = re.compile(rf'(<!-- BEGIN GENERATED: {name} -->\n).*?(<!-- END GENERATED: '
                             rf'{name} -->)', re.S)
        if not pattern.search(text):
            raise ValueError(f'no generated block {name!r}')
        text = pattern.sub(lambda m: m.group(1) + BLOCKS[name]() + '\n' + m.group(2), text)
    return text


def _read(path):
    with open(path) as f:
        return f.read()


def generated(root):
    """{path: the content this module generates for it} under the repository ``root``."""
    out = {}
    for rel, blocks in DOCUMENTS.items():
        path = os.path.join(root, rel)
        out[path] = render(_read(path), blocks)
    for rel, fn in FILES.items():
        out[os.path.join(root, rel)] = fn()
    return out


def stale_files(root):
    """Paths under ``root`` whose content differs from what this module generates."""
    return [path for path, text in generated(root).items()
            if not os.path.exists(path) or _read(path) != text]


def main(argv=None):
    p = argparse.ArgumentParser(prog='python -m tools.reference_docs', description=__doc__)
    p.add_argument('--root', default='.', help='the repository (default: .)')
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument('--write', action='store_true')
    g.add_argument('--check', action='store_true')
    args = p.parse_args(argv)
    if args.check:
        stale = stale_files(args.root)
        for path in stale:
            print(f'out of date: {path} (run `make docs`)', file=sys.stderr)
        return 1 if stale else 0
    for path, text in generated(args.root).items():
        with open(path, 'w') as f:
            f.write(text)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
