"""The launch files: what they declare and start, read with ast (CI has no launch_ros), and
with launch_ros, when it is importable, the node actions they generate."""

import ast
import os
import re

import pytest

import msg_defs

PKG = 'sprayer_control'
#: Each launch file: the nodes it starts itself, the launch files it includes.
LAUNCH_FILES = {
    'flow_sim.launch.py': ({'flow_plant', 'flow_controller', 'sim_clock'}, set()),
    'boom_sim.launch.py': ({'boom_plant', 'ultrasonic_sensor', 'boom_controller', 'sim_clock'},
                           set()),
    'sprayer_sim.launch.py': (set(), {'flow_sim.launch.py', 'boom_sim.launch.py'}),
    'machine.launch.py': ({'flow_controller', 'boom_controller'}, set()),
    'full_boom_sim.launch.py': ({'full_boom_plant', 'ultrasonic_sensor', 'full_boom_controller',
                                 'sim_clock'}, set()),
    'field_sim.launch.py': ({'field_drive', 'section_controller', 'rate_controller',
                             'sprayer_plant', 'sim_clock'}, set()),
}
#: Each launch file's arguments: the namespace, one per parameter file, the tuning choices of
#: its controllers; use_sim_time only where the time source is a choice (not in the sims,
#: whose sim_clock is the time source); frame_prefix where a node has frame ids.
ARGUMENTS = {
    'flow_sim.launch.py': {'namespace', 'flow_file', 'flow_sim_file', 'solver'},
    'boom_sim.launch.py': {'namespace', 'boom_file', 'boom_sim_file', 'boom_tuning_file',
                           'frame_prefix'},
    'sprayer_sim.launch.py': {'namespace', 'flow_file', 'flow_sim_file', 'boom_file',
                              'boom_sim_file', 'solver', 'boom_tuning_file', 'frame_prefix'},
    'machine.launch.py': {'namespace', 'flow_file', 'boom_file', 'use_sim_time', 'solver',
                          'boom_tuning_file', 'frame_prefix'},
    'full_boom_sim.launch.py': {'namespace', 'full_boom_file', 'full_boom_sim_file',
                                'frame_prefix'},
    'field_sim.launch.py': {'namespace', 'field_file', 'sprayer', 'speed_kmh',
                            'real_time_factor', 'frame_prefix'},
}
#: The launch files whose node parameters are computed (from the field and the sprayer), not
#: read from config files.
COMPUTED = {'field_sim.launch.py'}


def _tree(repo, name):
    return ast.parse((repo / 'launch' / name).read_text())


def _calls(tree, func_name):
    """Every call of ``func_name`` (a plain name or an attribute) in ``tree``."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            if getattr(f, 'id', None) == func_name or getattr(f, 'attr', None) == func_name:
                yield node


def _keywords(call):
    return {k.arg: k.value for k in call.keywords}


def _literal(tree, node):
    """The value of ``node``: a literal, or a module-level constant's name."""
    if isinstance(node, ast.Name):
        node = next(a.value for a in tree.body if isinstance(a, ast.Assign)
                    and getattr(a.targets[0], 'id', None) == node.id)
    return ast.literal_eval(node)


def _declared(tree):
    return {c.args[0].value for c in _calls(tree, 'DeclareLaunchArgument')}


def _strings(tree):
    return {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant)
            and isinstance(n.value, str)}


def _console_scripts(repo):
    """The executables setup.py's console_scripts declare."""
    tree = ast.parse((repo / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    return {ast.literal_eval(e).split('=')[0].strip() for e in value.elts}
    raise AssertionError('setup.py declares no console_scripts')


def _documented_arguments(repo):
    """docs/launch.md: the arguments in the table under each launch file's heading."""
    documented, current = {}, None
    for line in (repo / 'docs' / 'launch.md').read_text().splitlines():
        heading = re.match(r'###\s+`([\w.]+\.launch\.py)`', line)
        if heading:
            current = documented.setdefault(heading.group(1), set())
        elif line.startswith('#'):
            current = None
        elif current is not None:
            row = re.match(r'\|\s*`(\w+)`\s*\|', line)
            if row:
                current.add(row.group(1))
    return documented


def _documented_defaults(repo, argument):
    """docs/launch.md: {launch file: the default column of ``argument``'s row}."""
    defaults, current = {}, None
    for line in (repo / 'docs' / 'launch.md').read_text().splitlines():
        heading = re.match(r'###\s+`([\w.]+\.launch\.py)`', line)
        if heading:
            current = heading.group(1)
        elif line.startswith('#'):
            current = None
        elif current is not None:
            row = re.match(rf'\|\s*`{argument}`\s*\|\s*([^|]*?)\s*\|', line)
            if row:
                defaults[current] = row.group(1)
    return defaults


def _declared_default(tree, argument):
    """The default_value of ``argument``'s DeclareLaunchArgument: a literal, or a name the
    launch file imports from sprayer_control.ros.launch_args."""
    from sprayer_control.ros import launch_args
    (call,) = [c for c in _calls(tree, 'DeclareLaunchArgument') if c.args[0].value == argument]
    value = _keywords(call)['default_value']
    if isinstance(value, ast.Name) and hasattr(launch_args, value.id):
        return getattr(launch_args, value.id)
    return _literal(tree, value)


def test_frame_prefix_follows_the_namespace_in_the_simulations_and_not_on_the_machine(repo):
    """The simulations' frame_prefix defaults to 'auto' (their nodes stamp the frames the
    launch gives them); machine.launch.py's to '', robot_state_publisher's default: there
    the frames are the drivers', which a namespace does not rename. docs/launch.md says
    the same."""
    from sprayer_control.ros.launch_args import AUTO_PREFIX
    documented = _documented_defaults(repo, 'frame_prefix')
    names = sorted(n for n in LAUNCH_FILES if 'frame_prefix' in ARGUMENTS[n])
    assert set(documented) == set(names)
    for name in names:
        default = _declared_default(_tree(repo, name), 'frame_prefix')
        assert default == ('' if name == 'machine.launch.py' else AUTO_PREFIX), name
        assert documented[name] == (f'`{default}`' if default else 'empty'), name


def test_the_launch_folder_holds_the_launch_files(repo):
    assert {p.name for p in (repo / 'launch').iterdir() if p.suffix == '.py'} == set(
        LAUNCH_FILES)


@pytest.mark.parametrize('name', sorted(LAUNCH_FILES))
def test_declares_the_documented_arguments(repo, name):
    assert _declared(_tree(repo, name)) == ARGUMENTS[name]
    assert _documented_arguments(repo).get(name) == ARGUMENTS[name], 'docs/launch.md'


@pytest.mark.parametrize('name', sorted(LAUNCH_FILES))
def test_nodes_are_declared_executables_named_as_their_parameter_keys(repo, name):
    tree = _tree(repo, name)
    scripts = _console_scripts(repo)
    started = set()
    for call in _calls(tree, 'Node'):
        kw = _keywords(call)
        assert _literal(tree, kw['package']) == PKG
        executable = _literal(tree, kw['executable'])
        assert executable in scripts
        # config/*.yaml key each node as /**/<name>: the name must be the node's own.
        assert _literal(tree, kw['name']) == executable
        ns = kw['namespace']
        if isinstance(ns, ast.List):        # a sensor's namespace under the launch's
            assert executable == 'ultrasonic_sensor' and len(ns.elts) == 2
            assert 'boom_sensor_namespace' in ast.unparse(ns.elts[1])
            ns = ns.elts[0]
        if isinstance(ns, ast.Name):        # the launch's namespace, named once
            ns = next(a.value for a in ast.walk(tree) if isinstance(a, ast.Assign)
                      and getattr(a.targets[0], 'id', None) == ns.id)
        assert isinstance(ns, ast.Call) and ns.func.id == 'LaunchConfiguration'
        assert _literal(tree, ns.args[0]) == 'namespace'
        assert _literal(tree, kw['output']) == 'screen'
        assert 'parameters' in kw
        started.add(executable)
    assert started == LAUNCH_FILES[name][0]


@pytest.mark.parametrize('name', sorted(LAUNCH_FILES))
def test_names_only_config_files_and_launch_files_that_exist(repo, name):
    strings = _strings(_tree(repo, name))
    configs = {s for s in strings if s.endswith('.yaml')}
    assert bool(configs) != (name in COMPUTED), 'the defaults are the installed config files'
    assert configs <= {p.name for p in (repo / 'config').glob('*.yaml')}
    assert {s for s in strings if s.endswith('.launch.py')} == LAUNCH_FILES[name][1]


@pytest.mark.parametrize('name', sorted(n for n in LAUNCH_FILES if 'solver' in ARGUMENTS[n]))
def test_solver_choices_are_the_nodes(repo, name):
    from sprayer_control.flow.controller import FLOW_SOLVERS
    tree = _tree(repo, name)
    assert _literal(tree, ast.Name('SOLVERS')) == [''] + list(FLOW_SOLVERS)


def test_sprayer_sim_gives_each_loop_its_namespace_and_clock(repo):
    """Each loop's group: the namespace pushed, /clock remapped into it, then the include."""
    group = next(_calls(_tree(repo, 'sprayer_sim.launch.py'), 'GroupAction'))
    actions = group.args[0].elts
    assert [a.func.id for a in actions] == ['PushROSNamespace', 'SetRemap',
                                            'IncludeLaunchDescription']
    remap = _keywords(actions[1])
    assert ast.unparse(remap['src']) == 'CLOCK.name'
    assert ast.unparse(remap['dst']) == "CLOCK.name.lstrip('/')"


def test_setup_installs_the_launch_files(repo):
    assert 'launch/*.launch.py' in _strings(ast.parse((repo / 'setup.py').read_text()))


def test_readme_shows_each_launch_command(repo):
    text = (repo / 'README.md').read_text()
    for name in LAUNCH_FILES:
        assert f'ros2 launch {PKG} {name}' in text


# With launch_ros: generate each description and check its node actions.

def _launch_ros():
    return pytest.importorskip(
        'launch_ros', reason='launch_ros is not on the registry this project installs from; '
        'verified by hand with ros2 launch, see docs')


@pytest.fixture
def installed_share(repo, tmp_path, monkeypatch):
    """A prefix where FindPackageShare finds the repository's config/ and launch/."""
    _launch_ros()
    import tempfile
    monkeypatch.setattr(tempfile, 'tempdir', str(tmp_path))    # launch_ros's params files
    index = tmp_path / 'share' / 'ament_index' / 'resource_index' / 'packages'
    index.mkdir(parents=True)
    (index / PKG).touch()
    share = tmp_path / 'share' / PKG
    share.mkdir()
    for sub in ('config', 'launch'):
        (share / sub).symlink_to(repo / sub)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path))
    return share


def _node_actions(path, arguments):
    """The Node actions the launch file ``path`` yields with ``arguments``, substituted in the
    context they run in (namespace pushed, remaps set), the way LaunchService visits them."""
    from launch import LaunchContext
    from launch.launch_description_sources import get_launch_description_from_python_launch_file
    from launch_ros.actions import Node
    context = LaunchContext()
    context.launch_configurations.update(arguments)
    nodes = []

    def visit(entity):
        if isinstance(entity, Node):
            entity._perform_substitutions(context)
            params = [p for p, _ in entity._Node__expanded_parameter_arguments]
            nodes.append((entity.node_executable, entity.node_name, params,
                          entity.expanded_remapping_rules or []))
            return
        for sub in entity.visit(context) or []:
            visit(sub)
    visit(get_launch_description_from_python_launch_file(str(path)))
    return nodes


def _param(path, name):
    import yaml

    class Loader(yaml.SafeLoader):
        """launch_ros dumps a list parameter as a tuple (!!python/tuple); rcl's parser
        reads it as the sequence it is."""
    Loader.add_constructor('tag:yaml.org,2002:python/tuple',
                           lambda loader, node: loader.construct_sequence(node))
    with open(path) as fh:
        sections = yaml.load(fh, Loader=Loader).values()
    for section in sections:
        if name in section.get('ros__parameters', {}):
            return section['ros__parameters'][name]
    return None


@pytest.mark.parametrize('namespace', ['', 'left'])
def test_flow_sim_generates_the_readme_command_lines(installed_share, namespace):
    nodes = _node_actions(installed_share / 'launch' / 'flow_sim.launch.py',
                          {'namespace': namespace, 'solver': 'psf_sat'})
    config = installed_share / 'config'
    prefix = f'/{namespace}' if namespace else ''
    by_exe = {exe: (name, params, remaps) for exe, name, params, remaps in nodes}
    assert sorted(by_exe) == ['flow_controller', 'flow_plant', 'sim_clock']
    for exe, (name, params, remaps) in by_exe.items():
        assert name == f'{prefix}/{exe}'
        assert remaps == []
    assert by_exe['flow_plant'][1] == [str(config / 'flow_sim.yaml')]
    assert by_exe['sim_clock'][1] == [str(config / 'flow_sim.yaml')]
    controller = by_exe['flow_controller'][1]
    assert controller[:2] == [str(config / 'flow.yaml'), str(config / 'flow_sim.yaml')]
    assert _param(controller[2], 'solver') == 'psf_sat'


def test_an_empty_solver_keeps_the_files_and_a_wrong_one_stops_the_launch(installed_share):
    path = installed_share / 'launch' / 'machine.launch.py'
    nodes = _node_actions(path, {})
    flow = next(params for exe, _, params, _ in nodes if exe == 'flow_controller')
    assert [_param(p, 'solver') for p in flow[1:]] == [None]       # only use_sim_time
    assert _param(flow[1], 'use_sim_time') is False
    with pytest.raises(Exception, match='solver'):
        _node_actions(path, {'solver': 'fast'})
    with pytest.raises(RuntimeError, match='boom_tuning_file'):
        _node_actions(path, {'boom_tuning_file': str(installed_share / 'missing.yaml')})


def test_boom_tuning_file_is_loaded_after_the_boom_files(installed_share, tmp_path):
    tuning = tmp_path / 'itse.yaml'
    tuning.write_text("/**/boom_controller:\n  ros__parameters:\n    kp: 0.5\n")
    nodes = _node_actions(installed_share / 'launch' / 'boom_sim.launch.py',
                          {'boom_tuning_file': str(tuning)})
    config = installed_share / 'config'
    controller = next(params for exe, _, params, _ in nodes if exe == 'boom_controller')
    assert controller[:3] == [str(config / 'boom.yaml'), str(config / 'boom_sim.yaml'),
                              str(tuning)]
    assert [_param(p, 'frame_prefix') for p in controller[3:]] == ['']     # no namespace


def test_machine_runs_the_controllers_on_the_time_asked(installed_share):
    nodes = _node_actions(installed_share / 'launch' / 'machine.launch.py',
                          {'namespace': 'left', 'use_sim_time': 'true'})
    assert sorted((exe, name) for exe, name, _, _ in nodes) == [
        ('boom_controller', '/left/boom_controller'),
        ('flow_controller', '/left/flow_controller')]
    for _, _, params, _ in nodes:
        assert not any(p.endswith('_sim.yaml') for p in params)
        assert _param(params[-1], 'use_sim_time') is True


@pytest.mark.parametrize('namespace', ['', 'fleet/right'])
def test_sprayer_sim_runs_each_loop_in_its_namespace_on_its_own_clock(installed_share,
                                                                      namespace):
    nodes = _node_actions(installed_share / 'launch' / 'sprayer_sim.launch.py',
                          {'namespace': namespace})
    prefix = f'/{namespace}' if namespace else ''
    names = sorted(name for _, name, _, _ in nodes)
    assert names == sorted(
        [f'{prefix}/flow_loop/{n}' for n in ('flow_plant', 'flow_controller', 'sim_clock')]
        + [f'{prefix}/boom_loop/{n}' for n in ('boom_plant', 'ultrasonic_sensor',
                                               'boom_controller', 'sim_clock')])
    clock = msg_defs.CLOCK.name
    for exe, name, params, remaps in nodes:
        # Every node of a loop, its clock included, takes /clock from <loop namespace>/clock.
        assert remaps == [(clock, clock.lstrip('/'))], name
        loop = name.split('/')[-2].split('_')[0]
        configs = [p for p in params if '/config/' in p]
        assert configs and all(f'/config/{loop}' in p for p in configs), (name, params)
        # The boom's frames under the sprayer's prefix (auto: its namespace), not the loop's.
        framed = exe in ('ultrasonic_sensor', 'boom_controller')
        assert [_param(p, 'frame_prefix') for p in params if p not in configs] == (
            [f'{namespace}/' if namespace else ''] if framed else []), name


@pytest.mark.parametrize('arguments, prefix', [
    ({}, ''), ({'namespace': 'left'}, 'left/'), ({'namespace': 'fleet/right'}, 'fleet/right/'),
    ({'namespace': 'left', 'frame_prefix': ''}, ''),
    ({'namespace': 'left', 'frame_prefix': 'sprayer_2/'}, 'sprayer_2/')])
def test_frame_prefix_defaults_to_the_namespace(installed_share, arguments, prefix):
    """In the simulations, every node with frame ids gets frame_prefix, 'auto' (the default)
    the namespace and a slash; the others get none (they would warn of an unknown
    parameter). (machine.launch.py: test_the_machine_prefixes_no_frame_unless_asked.)"""
    framed = {'boom_sim.launch.py': {'ultrasonic_sensor', 'boom_controller'},
              'full_boom_sim.launch.py': {'ultrasonic_sensor', 'full_boom_controller',
                                          'full_boom_plant'},
              'field_sim.launch.py': {'field_drive', 'section_controller', 'rate_controller'}}
    for name, expected in framed.items():
        nodes = _node_actions(installed_share / 'launch' / name, dict(arguments))
        got = {}
        for exe, _, params, _ in nodes:
            values = [_param(p, 'frame_prefix') for p in params]
            got.setdefault(exe, set()).update(v for v in values if v is not None)
        assert {exe for exe, v in got.items() if v} == expected, name
        assert all(v == {prefix} for exe, v in got.items() if exe in expected), (name, got)


@pytest.mark.parametrize('arguments, prefix', [
    ({}, ''), ({'namespace': 'left'}, ''),
    ({'namespace': 'left', 'frame_prefix': 'auto'}, 'left/'),
    ({'namespace': 'left', 'frame_prefix': 'sprayer_2/'}, 'sprayer_2/')])
def test_the_machine_prefixes_no_frame_unless_asked(installed_share, arguments, prefix):
    """machine.launch.py: boom_controller gets frame_prefix '' by default, under a namespace
    too (it expects the frames the drivers stamp), the namespace with 'auto'; the flow
    controller, without frame ids, none."""
    nodes = _node_actions(installed_share / 'launch' / 'machine.launch.py', dict(arguments))
    got = {exe: [v for v in (_param(p, 'frame_prefix') for p in params) if v is not None]
           for exe, _, params, _ in nodes}
    assert got == {'flow_controller': [], 'boom_controller': [prefix]}


def test_field_sim_gives_each_node_the_field_graphs_parameters(installed_share, tmp_path):
    """Each node under the namespace with the parameters field_graph_params computes for
    the arguments (the field's local boundary and prescription written for the
    controllers, the clock told to exit); a field file that is not there, a speed that is
    not a number, a sprayer not shipped stop the launch. (installed_share puts the
    temporary files, the field_sim_* folder too, under tmp_path.)"""
    path = installed_share / 'launch' / 'field_sim.launch.py'
    nodes = _node_actions(path, {'namespace': 'left', 'sprayer': 'field_24m',
                                 'speed_kmh': '10', 'real_time_factor': '1'})
    by_exe = {exe: (name, params) for exe, name, params, _ in nodes}
    assert sorted(by_exe) == sorted(LAUNCH_FILES['field_sim.launch.py'][0])
    for exe, (name, params) in by_exe.items():
        assert name == f'/left/{exe}' and len(params) == 1
    drive = by_exe['field_drive'][1][0]
    assert (_param(drive, 'field_file'), _param(drive, 'sprayer'),
            _param(drive, 'speed_kmh')) == ('demo', 'field_24m', 10.0)
    boundary = _param(by_exe['section_controller'][1][0], 'boundary_file')
    prescription = _param(by_exe['rate_controller'][1][0], 'prescription_file')
    assert os.path.isfile(boundary) and os.path.isfile(prescription)
    assert _param(by_exe['sim_clock'][1][0], 'exit_when_done') is True
    assert _param(by_exe['sim_clock'][1][0], 'real_time_factor') == 1.0
    assert _param(by_exe['sim_clock'][1][0], 'use_sim_time') is False
    assert _param(by_exe['rate_controller'][1][0], 'use_sim_time') is True
    for exe in ('field_drive', 'section_controller', 'rate_controller'):
        assert _param(by_exe[exe][1][0], 'frame_prefix') == 'left/'
    with pytest.raises(RuntimeError, match='field_file'):
        _node_actions(path, {'field_file': str(tmp_path / 'missing.geojson')})
    with pytest.raises(RuntimeError, match='speed_kmh'):
        _node_actions(path, {'speed_kmh': 'fast'})
    with pytest.raises(Exception, match='sprayer'):
        _node_actions(path, {'sprayer': 'tractor'})


# The end of a simulation and its static transforms.

SIM_LAUNCHES = {'flow_sim.launch.py': 'flow_sim.yaml', 'boom_sim.launch.py': 'boom_sim.yaml',
                'full_boom_sim.launch.py': 'full_boom_sim.yaml'}
#: The launch files that place a boom and its sensors in /tf_static.
WITH_FRAMES = ('boom_sim.launch.py', 'full_boom_sim.launch.py')


@pytest.mark.parametrize('name', sorted(SIM_LAUNCHES))
def test_a_simulation_launch_ends_with_its_clock(repo, name):
    """The sim_clock Node is the target of end_with_scenario, and the sim file tells the
    clock to exit at duration_s (> 0)."""
    import yaml
    tree = _tree(repo, name)
    clock = next(a for a in ast.walk(tree) if isinstance(a, ast.Assign)
                 and getattr(a.targets[0], 'id', None) == 'clock')
    assert _literal(tree, _keywords(clock.value)['executable']) == 'sim_clock'
    (call,) = _calls(tree, 'end_with_scenario')
    assert [ast.unparse(a) for a in call.args] == ['clock', 'context']
    sim = yaml.safe_load((repo / 'config' / SIM_LAUNCHES[name]).read_text())
    params = sim['/**/sim_clock']['ros__parameters']
    assert params['exit_when_done'] is True and params['duration_s'] > 0


def test_every_launched_clock_waits_a_discovery_round_after_it_sees_the_graph(repo):
    """Launched, each node is a process of its own and DDS discovery is per process: the
    clock of every multi-process graph (the sim files of flow_sim, boom_sim and
    full_boom_sim, which sprayer_sim.launch.py includes; field_sim's field_graph_params; a
    clock started by ``ros2 run`` with its default) waits, once it sees the graph, longer
    than Fast DDS's participant announcement period (3 s): a producer that missed a
    consumer's first announcements has found it at the next one before t > 0."""
    import tempfile
    import yaml
    from sprayer_control.common.params import defaults
    from sprayer_sim.harness.field_graph import field_graph_params
    from sprayer_sim.nodes.sim_clock import (DDS_ANNOUNCEMENT_PERIOD_S, DISCOVERY_DELAY_S,
                                             SIM_CLOCK_PARAMS)
    assert DDS_ANNOUNCEMENT_PERIOD_S == 3.0
    delays = {}
    for name, sim_file in SIM_LAUNCHES.items():
        sim = yaml.safe_load((repo / 'config' / sim_file).read_text())
        delays[name] = sim['/**/sim_clock']['ros__parameters']['start_delay_s']
    with tempfile.TemporaryDirectory() as tmp:
        delays['field_sim.launch.py'] = \
            field_graph_params('demo', 'seed_rig', 12.0, tmp)['sim_clock']['start_delay_s']
    delays['ros2 run'] = defaults(SIM_CLOCK_PARAMS)['start_delay_s']
    assert delays == dict.fromkeys(delays, DISCOVERY_DELAY_S)
    assert DISCOVERY_DELAY_S > DDS_ANNOUNCEMENT_PERIOD_S
    # Every simulation launch file that starts a clock is covered.
    clocks = {name for name, (nodes, _) in LAUNCH_FILES.items() if 'sim_clock' in nodes}
    assert clocks == set(delays) - {'ros2 run'}


def test_the_field_simulation_starts_the_graph_the_tests_run_and_ends_with_its_clock(repo):
    """field_sim.launch.py: every node gets its parameters from field_graph_params (what
    tests/test_field_graph.py runs in one process), the clock exits at the end of the path
    and ends the launch; the sprayer choices are the shipped sprayers; without ROS, the
    graph's clock stops on the last tick of the demo field's path."""
    from sprayer_sim.harness.field_graph import field_graph_params, FIELD_NODES
    from sprayer_sim.nodes.field_drive import field_drive
    from sprayer_sim.plants.sprayer import known_sprayers, load_sprayer
    tree = _tree(repo, 'field_sim.launch.py')
    (call,) = _calls(tree, 'field_graph_params')
    for node in _calls(tree, 'Node'):
        (params,) = _keywords(node)['parameters'].elts
        name = _literal(tree, _keywords(node)['name'])
        assert ast.unparse(params) == f"params['{name}']"
    clock = next(a for a in ast.walk(tree) if isinstance(a, ast.Assign)
                 and getattr(a.targets[0], 'id', None) == 'clock')
    assert _literal(tree, _keywords(clock.value)['executable']) == 'sim_clock'
    (end,) = _calls(tree, 'end_with_scenario')
    assert [ast.unparse(a) for a in end.args] == ['clock', 'context']
    assert "params['sim_clock'].update(exit_when_done=True, real_time_factor=pace)" in \
        ast.unparse(tree)
    assert set(_literal(tree, ast.Name('SPRAYERS'))) <= set(known_sprayers())
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        params = field_graph_params('demo', 'field_24m', 12.0, tmp)
    assert set(params) == set(FIELD_NODES) == LAUNCH_FILES['field_sim.launch.py'][0]
    drive, _, _ = field_drive('demo', load_sprayer('field_24m'), 12.0)
    ts = load_sprayer('field_24m').sample_time_s
    span = params['sim_clock']['duration_s']
    assert drive.duration_s - ts < span <= drive.duration_s
    assert f'The whole demo field is {span:.1f} s of simulated' in \
        (repo / 'docs' / 'launch.md').read_text().replace('\n', ' ')
    assert all(p['use_sim_time'] is (name != 'sim_clock') for name, p in params.items())


@pytest.mark.parametrize('name', sorted(LAUNCH_FILES))
def test_the_boom_simulations_publish_their_frames(repo, name):
    calls = list(_calls(_tree(repo, name), 'static_transform_publishers'))
    assert len(calls) == (name in WITH_FRAMES)


def test_the_static_transform_publisher_is_skipped_without_tf2():
    from sprayer_sim.harness.launch_actions import tf2_installed
    if tf2_installed():
        pytest.skip('tf2_ros is installed: the launch files add its publishers')
    from sprayer_sim.frames import boom_transforms
    from sprayer_sim.harness.launch_actions import static_transform_publishers
    from sprayer_sim.plants.boom import BOOM_PLANT_PARAMS
    plant = {s.name: s.default for s in BOOM_PLANT_PARAMS}
    assert static_transform_publishers(boom_transforms(plant, 's'), 'left') == []


def _pose(transforms, frame):
    """``frame``'s position in the chain's root and its beam direction (its x axis)."""
    from scipy.spatial.transform import Rotation
    import numpy as np
    by_child = {t.child: t for t in transforms}
    position, axis = np.zeros(3), np.array([1.0, 0.0, 0.0])
    while frame in by_child:
        t = by_child[frame]
        # tf2's roll, pitch, yaw: about the fixed x, y, z axes in that order.
        rotation = Rotation.from_euler('xyz', t.rpy_rad)
        position = rotation.apply(position) + np.asarray(t.xyz_m)
        axis = rotation.apply(axis)
        frame = t.parent
    return frame, position, axis


def test_the_single_boom_sensor_is_where_the_plant_simulates_it(repo):
    """Its frame, from config/boom_sim.yaml as the nodes read it: behind the rear axle by
    the boom offset, at the plant geometry's sensor_y_m (> 0 right: REP 103's -y), at the
    plant's height over level ground, beam down."""
    from sprayer_sim.frames import BASE_FRAME, boom_transforms, file_values
    from sprayer_sim.plants.boom import BOOM_PLANT_PARAMS, boom_rig_from_config
    from sprayer_sim.sensors.ultrasonic import ULTRASONIC_PARAMS
    sim_file = repo / 'config' / 'boom_sim.yaml'
    plant = file_values(sim_file, 'boom_plant', BOOM_PLANT_PARAMS)
    frame_id = file_values(sim_file, 'ultrasonic_sensor', ULTRASONIC_PARAMS)['frame_id']
    transforms = boom_transforms(dict(plant, pivot_y_m=0.5), frame_id)
    model, motion = boom_rig_from_config(dict(plant, pivot_y_m=0.5))
    root, position, beam = _pose(transforms, frame_id)
    assert root == BASE_FRAME and frame_id == 'boom_height_sensor'
    assert position == pytest.approx([-motion.geometry.boom_offset_m,
                                      -motion.geometry.sensor_y_m, model.height_m])
    assert motion.geometry.sensor_y_m == pytest.approx(7.5)
    assert beam == pytest.approx([0.0, 0.0, -1.0])
    assert transforms[0].arguments() == [
        '--x', '-1.0', '--y', '-0.5', '--z', '1.0', '--roll', '0.0', '--pitch', '0.0',
        '--yaw', '0.0', '--frame-id', 'base_link', '--child-frame-id', 'boom']


def test_the_full_boom_sensors_are_where_the_plant_simulates_them(repo):
    """Each sensor's frame (the controller's frame ids, config/full_boom.yaml) at the
    plant's sensor_y_m, look_ahead_m ahead of the nozzle line, at the boom's height at
    rest; a frame id list of another length is refused."""
    from sprayer_control.boom.full_supervisor import FULL_BOOM_SUPERVISOR_PARAMS
    from sprayer_sim.frames import file_values, full_boom_transforms
    from sprayer_sim.plants.full_boom_rig import FULL_BOOM_PLANT_PARAMS, full_boom_from_config
    plant = file_values(repo / 'config' / 'full_boom_sim.yaml', 'full_boom_plant',
                        FULL_BOOM_PLANT_PARAMS)
    ids = file_values(repo / 'config' / 'full_boom.yaml', 'full_boom_controller',
                      FULL_BOOM_SUPERVISOR_PARAMS)['sensor_frame_ids']
    boom = full_boom_from_config(plant)
    transforms = full_boom_transforms(plant, ids)
    assert len(transforms) == 1 + len(ids) == 4
    for frame_id, y in zip(ids, boom.sensor_y_m):
        _, position, beam = _pose(transforms, frame_id)
        assert position == pytest.approx([boom.look_ahead_m, -y,
                                          float(boom.heights_m([y])[0])])
        assert beam == pytest.approx([0.0, 0.0, -1.0])
    with pytest.raises(ValueError, match='2 sensor frame ids'):
        full_boom_transforms(plant, ids[:2])


def test_the_transforms_name_their_frames_under_the_prefix(repo):
    """Under frame_prefix, every frame of /tf_static is the prefixed one the nodes publish
    or expect, at the same place as without it."""
    from sprayer_control.boom.full_supervisor import FULL_BOOM_SUPERVISOR_PARAMS
    from sprayer_sim.frames import boom_transforms, file_values, full_boom_transforms
    from sprayer_sim.plants.boom import BOOM_PLANT_PARAMS
    from sprayer_sim.plants.full_boom_rig import FULL_BOOM_PLANT_PARAMS
    boom = file_values(repo / 'config' / 'boom_sim.yaml', 'boom_plant', BOOM_PLANT_PARAMS)
    full = file_values(repo / 'config' / 'full_boom_sim.yaml', 'full_boom_plant',
                       FULL_BOOM_PLANT_PARAMS)
    ids = file_values(repo / 'config' / 'full_boom.yaml', 'full_boom_controller',
                      FULL_BOOM_SUPERVISOR_PARAMS)['sensor_frame_ids']
    for make in (lambda p: boom_transforms(boom, 'boom_height_sensor', p),
                 lambda p: full_boom_transforms(full, ids, p)):
        plain, prefixed = make(''), make('left/')
        assert [('left/' + t.parent, 'left/' + t.child, t.xyz_m, t.rpy_rad) for t in plain] \
            == [(t.parent, t.child, t.xyz_m, t.rpy_rad) for t in prefixed]
        assert prefixed[0].parent == 'left/base_link'


def test_the_frames_read_the_parameters_the_nodes_declare(tmp_path):
    """file_values gives what the plant and sensor nodes get from the same file (a file
    that changes the geometry and the frame id)."""
    import rclpy
    from rclpy.context import Context
    from sprayer_sim.frames import file_values
    from sprayer_sim.harness.graph import pick_domain_id
    from sprayer_sim.nodes.boom_plant import BoomPlantNode
    from sprayer_sim.nodes.ultrasonic_sensor import UltrasonicSensorNode
    from sprayer_sim.plants.boom import BOOM_PLANT_PARAMS
    from sprayer_sim.sensors.ultrasonic import ULTRASONIC_PARAMS
    path = tmp_path / 'sim.yaml'
    path.write_text('/**/boom_plant:\n  ros__parameters:\n    boom_offset_m: 2.0\n'
                    '    sensor_lever_m: 9.5\n/**/ultrasonic_sensor:\n  ros__parameters:\n'
                    "    frame_id: 'left_tip'\n")
    context = Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path)], context=context,
               domain_id=pick_domain_id())
    try:
        for node_cls, specs in ((BoomPlantNode, BOOM_PLANT_PARAMS),
                                (UltrasonicSensorNode, ULTRASONIC_PARAMS)):
            node = node_cls(context=context)
            values = file_values(path, node.get_name(), specs)
            for spec in specs:
                got = node.get_parameter(spec.name).value
                got = tuple(got) if isinstance(got, (list, tuple)) else got
                assert got == values[spec.name], spec.name
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    assert file_values(path, 'boom_plant', BOOM_PLANT_PARAMS)['sensor_lever_m'] == 9.5
    assert file_values(path, 'ultrasonic_sensor', ULTRASONIC_PARAMS)['frame_id'] == 'left_tip'


def test_the_launch_ends_when_the_last_clock_has_exited_or_one_fails():
    """end_with_scenario's handlers, as LaunchService runs them: two loops' clocks, the
    first to end leaves the launch running, the second shuts it down; a clock that fails
    shuts it down at once."""
    pytest.importorskip('launch.actions', reason='launch is not on the registry this project '
                        'installs from; checked by hand with LaunchService, see docs/launch.md')
    from launch import LaunchContext
    from launch.actions import ExecuteProcess, Shutdown
    from launch.events.process import ProcessExited
    from sprayer_sim.harness.launch_actions import end_with_scenario

    def exit_of(clock, handler, context, code):
        event = ProcessExited(action=clock, name='sim_clock', cmd=['sim_clock'], cwd=None,
                              env=None, pid=1, returncode=code)
        assert handler.event_handler.matches(event)
        entities = handler.event_handler.handle(event, context) or []
        return [type(e) for e in entities]

    context = LaunchContext()
    clocks = [ExecuteProcess(cmd=['sim_clock']) for _ in range(2)]
    handlers = [end_with_scenario(clock, context) for clock in clocks]
    assert exit_of(clocks[1], handlers[1], context, 0) == []
    assert exit_of(clocks[0], handlers[0], context, 0) == [Shutdown]
    context = LaunchContext()
    clocks = [ExecuteProcess(cmd=['sim_clock']) for _ in range(2)]
    handlers = [end_with_scenario(clock, context) for clock in clocks]
    assert exit_of(clocks[0], handlers[0], context, 1) == [Shutdown]
