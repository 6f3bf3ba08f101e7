"""The boom loop with the plant and the sensor on one host and the controller on another,
against the same loop on one host; then the plant's cable pulled."""

import time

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
PERIOD_S = CTRL['sample_time_s']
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
        h.wait_for('ready')
        events['ready'] = time.time_ns()
        h.wait(NORMAL_S)
        events['down'] = time.time_ns()
        if several:
            topo.set_link('plant', False)
            try:
                h.wait(OUTAGE_S)
            finally:
                events['up'] = time.time_ns()
                topo.set_link('plant', True)
            h.wait(RECOVERY_S)
        seen = h.collect()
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
    down, up = ev['down'], ev['up']

    # The plant: the last command it had; its load-holding valve locks the cylinder at its
    # first sample more than command_timeout_s later (that sample's own lateness aside) and
    # keeps it locked until the cable is back.
    last_cmd = an.last_before(plant[COMMAND], up)
    cylinder = sorted(plant[CYLINDER], key=lambda s: s[1])
    lock = next(s for s in cylinder if s[1] > last_cmd[1] and s[3] == 0.0)
    before_lock = max(s[1] for s in cylinder if s[1] < lock[1])
    lock_late_s = max(0.0, (lock[1] - before_lock) / NS - PLANT['sample_time_s'])
    lock_s = (lock[1] - last_cmd[1]) / NS
    locked = an.window(cylinder, lock[1], up)
    assert LOCK_S - PLANT['sample_time_s'] < lock_s, lock_s
    assert lock_s <= LOCK_S + PLANT['sample_time_s'] + lock_late_s + 1e-3, (lock_s, lock_late_s)
    assert all(s[2] == lock[2] and s[3] == 0.0 for s in locked), locked[:5]
    assert an.window(an.statuses(plant[DIAG], '/boom_plant', 2, 'locked'), lock[1], up)

    # The controller: the last cylinder position it had; the valve stopped (0 V) from the
    # first control instant more than cylinder_timeout_s later until the cable is back;
    # /diagnostics ERROR.
    last_cyl = an.last_before(ctrl[CYLINDER], up)
    commands = sorted(ctrl[COMMAND], key=lambda s: s[1])
    hold = next(s for s in commands if s[1] > last_cyl[1] and s[2] == 0.0)
    before_hold = max(s[1] for s in commands if s[1] < hold[1])
    hold_late_s = max(0.0, (hold[1] - before_hold) / NS - PERIOD_S)
    hold_s = (hold[1] - last_cyl[1]) / NS
    assert STALE_S - PERIOD_S < hold_s <= STALE_S + PERIOD_S + hold_late_s + 1e-3, \
        (hold_s, hold_late_s)
    assert all(s[2] == 0.0 for s in an.window(commands, hold[1], up))
    error = an.first_after(an.statuses(ctrl[DIAG], '/boom_controller', 2, 'cylinder'), hold[1])
    assert error is not None and error[1] < up

    # Back: control engages without a bump (from the hold's 0 V, the first steps no larger
    # than the steps of normal control), the cylinder moves again.
    resumed = next(s for s in an.window(commands, up) if s[2] != 0.0)
    after = an.window(commands, before_hold_of(commands, resumed))
    moving = next(s for s in an.window(cylinder, up) if s[3] != 0.0)
    engage = an.max_step(after[:ENGAGE_STEPS + 1])
    recovery = {
        'cable_pulled_s': (up - down) / NS,
        'plant_lock_after_last_command_ms': lock_s * 1e3,
        'plant_lock_tick_late_ms': lock_late_s * 1e3,
        'controller_hold_after_last_cylinder_ms': hold_s * 1e3,
        'controller_hold_tick_late_ms': hold_late_s * 1e3,
        'controller_error_after_last_cylinder_s': (error[1] - last_cyl[1]) / NS,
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
