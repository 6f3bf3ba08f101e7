"""The full-boom controller's parameter files hold the settings the field crossings ran.

config/full_boom.yaml and config/full_boom_five.yaml are generated from
sprayer_control/boom/layouts.py; the crossings of docs/boom-field-courses.md build their
controller from the same settings (sprayer_sim.loops.boom_field.make_controller). Here the
file, read as text, goes through the node's own supervisor and must give the controller the
crossings measured, and the three-sensor file must not be the parameters' bare defaults
(their roll on the heights cost 1.4-2.3 mm RMSD on the undulating course).
"""

from pathlib import Path

import pytest
import yaml

from sprayer_control.boom.full_supervisor import FULL_BOOM_SUPERVISOR_PARAMS, FullBoomSupervisor
from sprayer_control.boom.layouts import layout_settings
from sprayer_control.common.params import defaults
from sprayer_sim.loops.boom_field import make_controller, SENSOR_LAYOUTS

REPO = Path(__file__).resolve().parents[1]
FILES = {'three': 'full_boom.yaml', 'five': 'full_boom_five.yaml'}


def _file_parameters(name):
    """The supervisor's parameters of a file (the node's own, such as autostart, left out;
    lists as tuples, as the node hands them on)."""
    text = yaml.safe_load((REPO / 'config' / name).read_text())
    names = {s.name for s in FULL_BOOM_SUPERVISOR_PARAMS}
    return {k: tuple(v) if isinstance(v, list) else v
            for k, v in text['/**/full_boom_controller']['ros__parameters'].items()
            if k in names}


@pytest.mark.parametrize('layout', sorted(FILES))
def test_the_parameter_file_gives_the_controller_the_crossings_ran(layout):
    node = FullBoomSupervisor(_file_parameters(FILES[layout])).controller.config
    crossing = make_controller('full', SENSOR_LAYOUTS[layout][0], layout=layout).config
    assert set(node) == set(crossing)
    different = {k: (node[k], crossing[k]) for k in node if node[k] != crossing[k]}
    assert not different


def test_the_three_sensor_file_is_not_the_bare_defaults():
    params = _file_parameters(FILES['three'])
    bare = defaults(FULL_BOOM_SUPERVISOR_PARAMS)
    assert params['band_gain'] == 0.0 != bare['band_gain']
    assert params['roll_gain_scale'] == 1e-4 < bare['roll_gain_scale']


def test_a_layout_with_the_imu_keeps_the_roll_and_an_unknown_layout_is_refused():
    assert 'roll_gain_scale' not in layout_settings('three', 'imu')
    assert layout_settings('three')['roll_gain_scale'] == 1e-4
    with pytest.raises(ValueError, match='layout must be one of'):
        layout_settings('seven')
