"""The package installs the ROS way: colcon build, ament index, executables, YAML files."""

import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

from ament_index_python.packages import get_package_prefix
import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter

from sprayer_control.boom.controller import BOOM_CONTROLLER_PARAMS
from sprayer_control.boom.full_supervisor import FULL_BOOM_SUPERVISOR_PARAMS
from sprayer_control.boom.layouts import layout_parameters
from sprayer_control.common.params import defaults
from sprayer_control.flow.supervisor import FLOW_SUPERVISOR_PARAMS
from sprayer_control.nodes.boom_controller import BoomControllerNode
from sprayer_control.nodes.flow_controller import FlowControllerNode
from sprayer_control.nodes.full_boom_controller import FullBoomControllerNode
from sprayer_sim.nodes.boom_plant import BoomPlantNode
from sprayer_sim.nodes.flow_plant import FlowPlantNode
from sprayer_sim.nodes.full_boom_plant import FullBoomPlantNode
from sprayer_sim.nodes.sim_clock import SimClockNode
from sprayer_sim.harness.graph import pick_domain_id
from sprayer_sim.nodes.ultrasonic_sensor import UltrasonicSensorNode
from sprayer_sim.plants.boom import BOOM_PLANT_PARAMS
from sprayer_sim.plants.flow import FLOW_PLANT_PARAMS
from sprayer_sim.plants.full_boom_rig import FULL_BOOM_PLANT_PARAMS
from sprayer_sim.sensors.ultrasonic import ULTRASONIC_PARAMS

PKG = 'sprayer_control'
REPO = Path(__file__).resolve().parent.parent
EXECUTABLES = ('flow_controller', 'flow_plant', 'sim_clock', 'sprayer-gpc-design',
               'sprayer-flow-demo', 'boom_controller', 'boom_plant', 'ultrasonic_sensor',
               'sprayer-boom-analyze', 'sprayer-tune-boom', 'sprayer-identify-cylinder',
               'sprayer-boom-demo', 'sprayer-replay', 'full_boom_controller', 'full_boom_plant',
               'field_drive')


@pytest.fixture(scope='module')
def colcon_install(repo, tmp_path_factory):
    """``colcon build`` of the package into a temporary directory; returns the install base."""
    base = tmp_path_factory.mktemp('colcon')
    colcon = shutil.which('colcon', path=os.path.dirname(sys.executable))
    assert colcon, 'colcon is installed with requirements-dev.txt'
    listing = subprocess.run([colcon, '--log-base', str(base / 'log'), 'list', '--paths',
                              str(repo)], capture_output=True, text=True, check=True).stdout
    assert listing.split()[:3] == [PKG, str(repo), '(ros.ament_python)'], listing
    subprocess.run([colcon, '--log-base', str(base / 'log'), 'build', '--paths', str(repo),
                    '--build-base', str(base / 'build'), '--install-base', str(base / 'install')],
                   check=True, capture_output=True, text=True, cwd=base)
    return base / 'install'


def test_every_executable_resolves_like_ros2_run(colcon_install, monkeypatch):
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(colcon_install / PKG))
    prefix = get_package_prefix(PKG)
    assert prefix == str(colcon_install / PKG)
    for exe in EXECUTABLES:
        path = os.path.join(prefix, 'lib', PKG, exe)
        assert os.access(path, os.X_OK), path
    share = colcon_install / PKG / 'share' / PKG
    assert (share / 'package.xml').exists()
    installed = {p.name for p in (share / 'config').iterdir()}
    assert installed == {p.name for p in (REPO / 'config').glob('*.yaml')} | \
        {'foxglove_layout.json'}
    assert {'flow.yaml', 'flow_sim.yaml', 'boom.yaml', 'boom_sim.yaml'} <= installed
    launch = {p.name for p in (share / 'launch').iterdir()}
    assert launch == {p.name for p in (REPO / 'launch').glob('*.launch.py')}
    assert len(launch) == 6


def test_installed_cli_runs(colcon_install):
    exe = colcon_install / PKG / 'lib' / PKG / 'sprayer-gpc-design'
    out = subprocess.run([str(exe), '--json'], capture_output=True, text=True, check=True,
                         env=_env(colcon_install)).stdout
    assert '"S"' in out


def _env(install):
    env = dict(os.environ)
    site = next((install / PKG / 'lib').glob('python3*/site-packages'))
    env['PYTHONPATH'] = os.pathsep.join([str(site), env.get('PYTHONPATH', '')])
    env['AMENT_PREFIX_PATH'] = str(install / PKG)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(pick_domain_id())
    return env


def test_installed_node_starts_and_stops_cleanly_on_sigint(colcon_install):
    exe = colcon_install / PKG / 'lib' / PKG / 'flow_plant'
    proc = subprocess.Popen([str(exe)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=_env(colcon_install))
    time.sleep(2.0)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=15)
    assert proc.returncode == 0, err
    assert 'Traceback' not in out + err


@pytest.mark.parametrize('param, reason', [
    ('nu:=40', 'Nu must be in'),                           # the node's own check
    ('n2:=abc', "expecting type 'INTEGER'"),               # rclpy's type check
    ('sample_time_s:=100.0', 'out of range'),              # rclpy's range check
])
def test_invalid_startup_parameters_fail_with_a_reason(colcon_install, param, reason):
    exe = colcon_install / PKG / 'lib' / PKG / 'flow_controller'
    proc = subprocess.run([str(exe), '--ros-args', '-p', param], capture_output=True,
                          text=True, timeout=30, env=_env(colcon_install))
    assert proc.returncode == 1
    assert 'cannot start' in proc.stdout + proc.stderr
    assert reason in proc.stdout + proc.stderr
    assert 'Traceback' not in proc.stdout + proc.stderr


@pytest.mark.parametrize('node_cls, specs, files, layout', [
    (FlowControllerNode, FLOW_SUPERVISOR_PARAMS, ['flow.yaml'], None),
    (FlowPlantNode, FLOW_PLANT_PARAMS, ['flow.yaml', 'flow_sim.yaml'], None),
    (BoomControllerNode, BOOM_CONTROLLER_PARAMS, ['boom.yaml'], None),
    (BoomPlantNode, BOOM_PLANT_PARAMS, ['boom.yaml', 'boom_sim.yaml'], None),
    (UltrasonicSensorNode, ULTRASONIC_PARAMS, ['boom_sim.yaml'], None),
    (FullBoomControllerNode, FULL_BOOM_SUPERVISOR_PARAMS, ['full_boom.yaml'], 'three'),
    (FullBoomControllerNode, FULL_BOOM_SUPERVISOR_PARAMS, ['full_boom_five.yaml'], 'five'),
    (FullBoomPlantNode, FULL_BOOM_PLANT_PARAMS, ['full_boom.yaml', 'full_boom_sim.yaml'], None),
])
def test_default_yaml_loads_with_the_ros_parser_and_matches_the_declarations(
        repo, node_cls, specs, files, layout):
    """Each file loads, and sets the declarations' defaults; the full-boom controller's
    files its sensor layout's settings over them (sprayer_control/boom/layouts.py)."""
    expected = defaults(specs)
    if layout:
        expected.update(layout_parameters(layout))
    args = ['--ros-args']
    for f in files:
        args += ['--params-file', str(repo / 'config' / f)]
    context = Context()
    rclpy.init(args=args, context=context, domain_id=pick_domain_id())
    try:
        node = node_cls(context=context)
        for name, default in expected.items():
            if default == ():
                continue        # an empty list cannot be typed in a parameter file: unset
            value = node.get_parameter(name).value
            value = tuple(value) if isinstance(value, (list, tuple)) or hasattr(
                value, 'tolist') else value
            assert value == default, name
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize('namespace', ['', 'left', 'fleet/right'])
def test_the_sim_configs_apply_under_any_namespace(repo, namespace):
    """The generated files key each node as /**/name: under a namespace they still set
    use_sim_time and the clock's scenario."""
    context = Context()
    rclpy.init(args=['--ros-args', '--params-file', str(repo / 'config' / 'flow_sim.yaml')],
               context=context, domain_id=pick_domain_id())
    try:
        for node_cls in (FlowControllerNode, FlowPlantNode):
            node = node_cls(context=context, namespace=namespace)
            assert node.get_parameter('use_sim_time').value is True
            node.destroy_node()
        clock = SimClockNode(context=context, namespace=namespace)
        assert clock.get_parameter('duration_s').value == 60.0
        clock.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_tuner_output_loads_into_the_boom_node(tmp_path):
    from sprayer_control.cli.boom_tools import tune_main
    out = tmp_path / 'tuned.yaml'
    assert tune_main(['--criterion', 'ise', '--seed', '1', '--particles', '60',
                      '--iterations', '10', '--out', str(out), '--quiet']) == 0
    context = Context()
    rclpy.init(args=['--ros-args', '--params-file', str(out)], context=context,
               domain_id=pick_domain_id())
    try:
        import yaml
        wanted = yaml.safe_load(out.read_text())['/**/boom_controller']['ros__parameters']
        node = BoomControllerNode(context=context)
        assert node.controller.tuning.kp == pytest.approx(wanted['kp'])
        assert node.controller.tuning.tf_s == pytest.approx(wanted['tf_s'])
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


NODE_CLASSES = (FlowControllerNode, FlowPlantNode, BoomControllerNode, BoomPlantNode,
                UltrasonicSensorNode, SimClockNode, FullBoomControllerNode, FullBoomPlantNode)


def test_no_parameter_defaults_to_a_value_a_dump_cannot_load_back():
    """ros2 param dump writes ±inf as text that ros2 param load refuses: no default is
    non-finite (a rate bound as wide as the duty range says "none")."""
    import math
    from sprayer_control.common.params import LIFECYCLE_PARAMS
    from tools.reference_docs import NODES
    for _, specs in NODES.values():
        for spec in tuple(specs) + LIFECYCLE_PARAMS:
            values = spec.default if isinstance(spec.default, tuple) else (spec.default,)
            assert all(math.isfinite(v) for v in values if isinstance(v, float)), spec.name


@pytest.mark.parametrize('node_cls', NODE_CLASSES)
def test_a_dump_of_the_parameters_loads_back(tmp_path, node_cls):
    """What ``ros2 param dump`` writes (the node's parameters under its full name) loads
    back through the ROS parameter-file parser with the same values."""
    import yaml
    context = Context()
    rclpy.init(context=context, domain_id=pick_domain_id())
    try:
        params = {'use_sim_time': False} if node_cls is SimClockNode else {}
        node = node_cls(context=context, namespace='left',
                        parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        dumped = {name: p.value.tolist() if hasattr(p.value, 'tolist') else p.value
                  for name, p in node._parameters.items()}
        dumped = {k: list(v) if isinstance(v, tuple) else v for k, v in dumped.items()}
        path = tmp_path / 'dump.yaml'
        path.write_text(yaml.safe_dump({node.get_fully_qualified_name():
                                        {'ros__parameters': dumped}}))
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    context = Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path)], context=context,
               domain_id=pick_domain_id())
    try:
        node = node_cls(context=context, namespace='left')
        for name, value in dumped.items():
            got = node.get_parameter(name).value
            got = list(got) if isinstance(got, (list, tuple)) or hasattr(got, 'tolist') else got
            assert got == value, name
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


def test_every_parameter_of_every_node_answers_get_and_describe():
    """What ``ros2 param dump`` does: list the names, then GetParameters and
    DescribeParameters for all of them in one request each. A parameter declared without a
    value (an empty array) made rclpy answer the whole request with nothing."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter_client import AsyncParameterClient
    context = Context()
    rclpy.init(context=context, domain_id=pick_domain_id())
    executor = SingleThreadedExecutor(context=context)
    nodes = []
    try:
        for i, node_cls in enumerate(NODE_CLASSES):
            params = [Parameter('use_sim_time', value=False)] if node_cls is SimClockNode \
                else []
            nodes.append(node_cls(context=context, namespace=f'n{i}',
                                  parameter_overrides=params))
        asker = rclpy.create_node('asker', context=context)
        nodes.append(asker)
        for node in nodes:
            executor.add_node(node)

        def call(future):
            executor.spin_until_future_complete(future, timeout_sec=10.0)
            assert future.done()
            return future.result()
        for node in nodes[:-1]:
            client = AsyncParameterClient(asker, node.get_fully_qualified_name())
            assert client.wait_for_services(timeout_sec=10.0)
            names = call(client.list_parameters()).result.names
            assert len(names) == len(node._parameters) > 1
            values = call(client.get_parameters(names)).values
            descriptors = call(client.describe_parameters(names)).descriptors
            assert len(values) == len(descriptors) == len(names), node.get_name()
            for name, value, desc in zip(names, values, descriptors):
                assert value.type != Parameter.Type.NOT_SET.value, (node.get_name(), name)
                assert desc.name == name and desc.type == value.type, (node.get_name(), name)
        # The empty defaults keep their spec: typed, read-only, and still overridable.
        plant = nodes[NODE_CLASSES.index(FlowPlantNode)]
        assert plant.get_parameter('faults').type_ == Parameter.Type.STRING_ARRAY
        assert plant.describe_parameter('faults').read_only
        override = FlowPlantNode(context=context, namespace='o', parameter_overrides=[
            Parameter('faults', value=['stale@1-2'])])
        assert list(override.get_parameter('faults').value) == ['stale@1-2']
        override.destroy_node()
    finally:
        for node in nodes:
            node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)


def _readme_ros_commands():
    """The shell lines of the README's "With ROS 2 Jazzy" code blocks."""
    import re
    text = (REPO / 'README.md').read_text()
    section = text[text.index('## With ROS 2 Jazzy'):text.index('## In Python')]
    return [line.strip() for block in re.findall(r'```sh\n(.*?)```', section, re.S)
            for line in block.splitlines() if line.strip() and not line.startswith('#')]


def test_the_readme_installs_the_pip_dependencies_where_pep_668_allows(colcon_install):
    """Ubuntu 24.04's Python refuses a system `pip install` (externally managed): the
    README installs into a venv that sees the apt packages, and builds with its Python,
    which colcon writes into every executable (checked on this build: the scripts run the
    interpreter colcon ran with)."""
    lines = _readme_ros_commands()
    venv = next(i for i, line in enumerate(lines) if 'python3 -m venv --system-site-packages'
                in line and 'COLCON_IGNORE' in line)
    pip = next(i for i, line in enumerate(lines) if 'pip install' in line)
    assert venv < pip and 'source venv/bin/activate' in lines[pip]
    # What pip installs is what setup.py needs and package.xml has no rosdep key for.
    import re
    needed = set(re.search(r"install_requires=\[(.*?)\]", (REPO / 'setup.py').read_text(),
                           re.S).group(1).replace("'", '').replace(',', ' ').split())
    keys = set(re.findall(r'<exec_depend>python3-([\w-]+)</exec_depend>',
                          (REPO / 'package.xml').read_text()))
    apt = {k for k in needed if k.lower() in keys or {'pyyaml': 'yaml'}.get(k) in keys}
    assert sorted(lines[pip].split('pip install')[1].split()) == sorted(
        needed - apt - {'setuptools'})
    assert any(line.startswith('python -m colcon build') for line in lines[pip + 1:])
    for exe in ('sprayer-tune-boom', 'flow_controller'):
        script = colcon_install / PKG / 'lib' / PKG / exe
        assert script.read_text().splitlines()[0] == '#!' + sys.executable


def test_the_readme_runs_the_commands_with_ros2_run():
    """After `source install/setup.bash` the console scripts are in lib/sprayer_control,
    where `ros2 run` looks and a shell does not: every command the ROS section runs goes
    through `ros2 run sprayer_control`."""
    import re
    commands = re.findall(r"'(sprayer-[\w-]+) = ", (REPO / 'setup.py').read_text())
    assert 'sprayer-tune-boom' in commands
    runs = 0
    for line in _readme_ros_commands():
        for exe in commands:
            if exe in line.split():
                assert f'ros2 run {PKG} {exe}' in line, line
                runs += 1
    assert runs
