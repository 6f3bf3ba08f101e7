"""The lock-step clock's schedule, barrier and scenario events (ROS-free)."""

import pytest

from sprayer_sim.harness.lockstep import Barrier, Event, EventPlayer, LockstepSchedule


def test_topics_are_due_at_multiples_of_their_period():
    s = LockstepSchedule(0.01, {'a': 0.01, 'b': 0.02, 'c': 0.3})
    assert s.due(0) == set()
    assert s.due(10_000_000) == {'a'}
    assert s.due(20_000_000) == {'a', 'b'}
    assert s.due(300_000_000) == {'a', 'b', 'c'}
    with pytest.raises(ValueError, match='multiple'):
        LockstepSchedule(0.02, {'a': 0.03})


def test_barrier_waits_for_a_message_of_this_tick_on_each_due_topic():
    b = Barrier()
    b.arm(5, {'a', 'b'})
    assert not b.offer('c', 5)        # not due: ignored
    assert not b.offer('b', 4)        # from an earlier tick: ignored
    assert not b.offer('a', 5)
    assert not b.offer('a', 5)        # a second message on a topic does not complete it
    assert b.offer('b', 5) and b.complete


def test_events_are_released_in_time_order_once():
    p = EventPlayer([Event(2.0, 'x', 2.0), Event(0.0, 'x', 1.0), Event(2.0, 'y', 3.0)])
    assert [e.value for e in p.until(0)] == [1.0]
    assert p.until(1_999_999_999) == []
    assert [e.value for e in p.until(2_000_000_000)] == [2.0, 3.0]
    assert p.until(10_000_000_000) == []
