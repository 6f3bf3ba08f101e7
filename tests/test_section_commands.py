"""The section commands the rate loop books at their own stamps (what the feedforward knows
of the nozzles open over each interval): late, repeated and many messages, slow valves, a
clock that goes back. Hand computations on the seed rig (4 sections of 4, 3, 3, 4 nozzles,
0.3 s rate period, 0.3 s valve latency unless set)."""

import pytest

from sprayer_sim.loops.rate_loop import make_supervisor, sprayer_config
from sprayer_sim.plants.sprayer import load_sprayer

SPEC = load_sprayer('seed_rig')
TS = int(round(SPEC.sample_time_s * 1e9))
ON, THREE, OFF = (True,) * 4, (True, True, True, False), (False,) * 4


def _supervisor(**config):
    c = sprayer_config(SPEC)
    c.update(config)
    return make_supervisor(c, 'gpc_preview')


def _instant(sup, k):
    sup.on_speed(k * TS, k * TS, 8.0 / 3.6)
    sup.control(k * TS)


def test_a_command_arriving_after_the_instant_it_was_stamped_before_is_booked_at_its_stamp():
    # No section message for the first three instants; the first, stamped 0.03 s before
    # the third, arrives just after it (DDS latency), the next before the fourth. The
    # valves closed 0.3 s after the first: all the interval from the fourth instant on.
    sup = _supervisor()
    for k in (1, 2, 3):
        _instant(sup, k)
    sup.on_sections(3 * TS + 1, 3 * TS - TS // 10, OFF)
    sup.on_sections(4 * TS - 1, 4 * TS - TS // 2, OFF)
    _instant(sup, 4)
    assert sup.commanded_at(3 * TS) == OFF
    assert sup.nozzles_over(4 * TS, SPEC.sample_time_s, 0.3) == [(0.0, 0)]


def test_each_of_twenty_commands_between_two_instants_is_known_at_its_own_stamp():
    # A section control 20 times faster than the loop (every 15 ms): the fourth section
    # closes at the second command of the third interval. Its valve follows 0.3 s later,
    # 1.5 of 20 steps into the interval from the fourth instant: the nozzles over it are
    # 14 for 7.5 % of it, then 10.
    sup = _supervisor()
    sub = TS // 20
    switch = 2 * TS + sub + sub // 2
    for k in range(1, 5):
        for j in range(20):
            stamp = (k - 1) * TS + j * sub + sub // 2
            sup.on_sections(stamp, stamp, THREE if stamp >= switch else ON)
        _instant(sup, k)
    assert sup.commanded_at(switch - 1) == ON
    assert sup.commanded_at(switch) == THREE
    pieces = sup.nozzles_over(3 * TS, SPEC.sample_time_s, 0.3)
    assert [n for _, n in pieces] == [14, 10]
    assert pieces[1][0] == pytest.approx(1.5 / 20)


def test_slow_valves_under_a_fast_section_control_are_known_a_latency_back():
    # Valves of 1.5 s, a section control every 20 ms (15 commands per interval): at each
    # instant the states in force are those commanded 1.5 s before, the switch's own
    # (hand: on before it, three from it), however many commands came since.
    lat_s = 1.5
    sup = _supervisor(section_latency_s=lat_s)
    sub = TS // 15
    switch = 2 * TS + 5 * sub
    for k in range(1, 20):
        for j in range(15):
            stamp = (k - 1) * TS + j * sub
            sup.on_sections(stamp + 1, stamp, THREE if stamp >= switch else ON)
        _instant(sup, k)
        then = k * TS - int(lat_s * 1e9)
        if then > 0:
            assert sup.commanded_at(then) == (THREE if then >= switch else ON), k


def test_a_command_republished_at_the_same_stamp_replaces_it():
    # The section node republishes at the stamp of its last command with every section
    # closed (it was deactivated on a paused clock), then sends the next command: the
    # valves got the closing at that stamp.
    sup = _supervisor()
    for k in (1, 2):
        sup.on_sections(k * TS, k * TS - TS // 2, ON)
        _instant(sup, k)
    stamp = 3 * TS - TS // 2
    sup.on_sections(stamp, stamp, ON)
    _instant(sup, 3)
    sup.on_sections(3 * TS + 1, stamp, OFF)
    sup.on_sections(4 * TS - 1, 4 * TS - TS // 2, OFF)
    _instant(sup, 4)
    assert sup.commanded_at(stamp - 1) == ON
    assert sup.commanded_at(stamp) == OFF


def test_after_the_clock_goes_back_only_the_new_time_lines_commands_count():
    # 29 instants with every section open, then the simulation restarts at 0: closed,
    # then the first three sections from 0.75 s. Over the fifth interval (1.5-1.8 s) the
    # three sections' 10 nozzles spray throughout: nothing of the old time line is in it.
    sup = _supervisor()
    for k in range(1, 30):
        sup.on_sections(k * TS - TS // 2, k * TS - TS // 2, ON)
        _instant(sup, k)
    for k in range(1, 6):
        stamp = k * TS - TS // 2
        sup.on_sections(stamp, stamp, THREE if k >= 3 else OFF)
        _instant(sup, k)
    assert sup.commanded_at(2 * TS) == OFF
    assert sup.commanded_at(3 * TS) == THREE
    assert sup.nozzles_over(5 * TS, SPEC.sample_time_s, 0.3) == [(0.0, 10)]
