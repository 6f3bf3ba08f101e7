"""The boom loop with the plant and the sensor on one host and the controller on another,
against the same loop on one host; then the plant's cable pulled."""


import numpy as np

import msg_defs
from sprayer_control.boom.controller import BOOM_CONTROLLER_PARAMS
from sprayer_control.common.params import merged
from sprayer_sim.plants.boom import BOOM_PLANT_PARAMS
from tests_multihost import analysis as an
from tests_multihost.hosts import CpuLoad, Hosts
from tests_multihost.netns import Topology

CTRL = merged(BOOM_CONTROLLER_PARAMS, {})
#: Flat ground: what the controller sees before and after the cable is pulled differs only
#: by the sensor's noise (5 mm), which keeps the cylinder moving.
PLANT_PARAMS = {'terrain': 'flat'}
#: Control steps after the hold that make the engage [steps].
ENGAGE_STEPS = 5
PLANT = merged(BOOM_PLANT_PARAMS, PLANT_PARAMS)
STALE_S = CTRL['cylinder_timeout_s']
LOCK_S = PLANT['command_timeout_s']
CYLINDER, COMMAND, HEIGHT = (msg_defs.BOOM_CYLINDER.name, msg_defs.BOOM_VALVE_COMMAND.name,
                             msg_defs.BOOM_HEIGHT.name)
DIAG = msg_defs.DIAGNOSTICS.name
NS = an.NS
NORMAL_S, OUTAGE_S, RECOVERY_S = 5.0, 3.0, 3.0


def run(workdir, several):
    """The boom loop on wall time; with ``several`` boom_plant and ultrasonic_sensor on one
    host, boom_controller on another and, after NORMAL_S, the plant's cable pulled for
    OUTAGE_S. Returns (controller host's samples, plant host's samples, {event: ns},
    busy cores)."""
    hosts = ('plant', 'ctrl') if several else ('one',)
    plant_host, ctrl_host = hosts if several else hosts * 2
    events = {}
    with Topology(hosts, bridge=several) as topo, Hosts(topo, workdir) as h, CpuLoad() as load:
        h.node(plant_host, 'sprayer_sim.nodes.boom_plant', **PLANT_PARAMS)
        h.node(plant_host, 'sprayer_sim.nodes.ultrasonic_sensor')
        h.node(ctrl_host, 'sprayer_control.nodes.boom_controller')
        h.probe(ctrl_host, [CYLINDER, COMMAND, HEIGHT, DIAG], ready=[CYLINDER, COMMAND, HEIGHT])
        if several:
            h.probe(plant_host, [CYLINDER, COMMAND, DIAG], ready=[CYLINDER, COMMAND])
        seen = h.run_with_outage(topo, events, NORMAL_S, OUTAGE_S, RECOVERY_S, cut=several)
        for name, (code, out) in h.stop_nodes().items():
            assert code == 0 and 'Traceback' not in out, (name, code, out)
    return seen[ctrl_host]['samples'], seen[plant_host]['samples'], events, load.busy_cores


def normal_figures(ctrl, plant, events):
    """Figures of the loop before the cable is pulled (from 1 s after the start)."""
    start, down = events['ready'] + NS, events['down']
    commands = an.window(ctrl[COMMAND], start, down)
    heights = np.array([s[2] for s in an.window(ctrl[HEIGHT], start, down)])
    plant_status = an.window(an.statuses(plant[DIAG], '/boom_plant'), start, down)
    errors = an.window(an.statuses(ctrl[DIAG], '/boom_controller', 2), start, down)
    command = an.timing(an.window(plant[COMMAND], start, down))
    cylinder = an.timing(an.window(ctrl[CYLINDER], start, down))
    return {
        **{f'command_{k}': v for k, v in command.items()},
        **{f'cylinder_{k}': v for k, v in cylinder.items() if k.startswith('delay')},
        'height_rms_error_m': float(np.sqrt(np.mean((heights - CTRL['height_setpoint_m']) ** 2))),
        'cylinder_locks': (int(plant_status[-1][5]['lock_events']) -
                           int(plant_status[0][5]['lock_events'])),
        'controller_error_statuses': len(errors),
        'largest_valve_step_v': an.max_step(commands),
    }


def test_the_boom_loop_on_one_host_and_on_two_with_the_plant_cut_off(tmp_path, figures):
    (tmp_path / 'one').mkdir()
    (tmp_path / 'two').mkdir()
    ctrl1, plant1, ev1, busy1 = run(tmp_path / 'one', several=False)
    figures.add('boom wall time: one host', {**normal_figures(ctrl1, plant1, ev1),
                                             'busy_cores': busy1})
    ctrl, plant, ev, busy = run(tmp_path / 'two', several=True)
    two = normal_figures(ctrl, plant, ev)
    figures.add('boom wall time: two hosts', {**two, 'busy_cores': busy})
    down, cut, up = ev['down'], ev['cut'], ev['up']

    # The plant: from its first sample more than command_timeout_s after the last command
    # that reached it, the load-holding valve keeps the cylinder locked (no motion) until
    # the cable is back; /diagnostics ERROR.
    cylinder = sorted(plant[CYLINDER], key=lambda s: s[1])
    lo, hi = an.last_across(plant[COMMAND], ctrl[COMMAND], cut, up)
    due = an.first_after(cylinder, hi + LOCK_S * NS)
    frozen = an.window(cylinder, due[1], up)
    assert frozen and all(s[2] == due[2] and s[3] == 0.0 for s in frozen), frozen[:3]
    lock = an.onset(cylinder, up, lambda s: s[3] == 0.0)
    assert lock[1] > lo + LOCK_S * NS, (lock, lo)
    assert an.window(an.statuses(plant[DIAG], '/boom_plant', 2, 'locked'), lock[1], up)
    lock_ms = an.ms(lock[1] - lo)
    command_spread_ms = an.ms(hi - lo)

    # The controller: from its first step more than cylinder_timeout_s after the last
    # cylinder position that reached it, the valve stopped (0 V) until the cable is back;
    # /diagnostics ERROR.
    commands = sorted(ctrl[COMMAND], key=lambda s: s[1])
    lo, hi = an.last_across(ctrl[CYLINDER], plant[CYLINDER], cut, up)
    stopped = an.window(commands, an.first_after(commands, hi + STALE_S * NS)[1], up)
    assert stopped and all(s[2] == 0.0 for s in stopped), stopped[:3]
    hold = an.onset(commands, up, lambda s: s[2] == 0.0)
    error = an.first_after(an.statuses(ctrl[DIAG], '/boom_controller', 2, 'cylinder'),
                           hold[1] - 1)
    assert error is not None and error[1] < up

    # Back: control engages without a bump (from the hold's 0 V, the first steps no larger
    # than the steps of normal control), the cylinder moves again.
    resumed = next(s for s in an.window(commands, up) if s[2] != 0.0)
    after = an.window(commands, before_hold_of(commands, resumed))
    moving = next(s for s in an.window(cylinder, up) if s[3] != 0.0)
    engage = an.max_step(after[:ENGAGE_STEPS + 1])
    recovery = {
        'cable_pulled_s': (up - down) / NS,
        'plant_lock_after_last_command_ms': lock_ms,
        'plant_last_command_uncertain_by_ms': command_spread_ms,
        'controller_stop_after_last_cylinder_ms': an.ms(hold[1] - lo),
        'controller_last_cylinder_uncertain_by_ms': an.ms(hi - lo),
        'controller_error_after_last_cylinder_s': (error[1] - lo) / NS,
        'first_control_after_cable_back_s': (resumed[1] - up) / NS,
        'cylinder_moving_after_cable_back_s': (moving[1] - up) / NS,
        'largest_valve_step_engage_v': engage,
        'largest_valve_step_after_v': an.max_step(after),
        'largest_valve_step_before_v': two['largest_valve_step_v'],
    }
    figures.add('boom wall time: plant cable pulled', recovery)
    assert engage <= two['largest_valve_step_v'], recovery


def before_hold_of(commands, sample):
    """The stamp of the command before ``sample`` (the last one of the hold)."""
    return max(s[1] for s in commands if s[1] < sample[1])
