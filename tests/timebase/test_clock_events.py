"""SimClock's events, watchers and settlers (timebase/clock.py): what a device that talks
unasked needs of a simulated clock."""
from __future__ import annotations

import pytest

from timebase.clock import SimClock


def test_a_sleep_stops_at_each_event_in_time_order():
    clock = SimClock()
    seen = []
    clock.call_at(0.3, lambda: seen.append(("b", clock.now())))
    clock.call_at(0.1, lambda: seen.append(("a", clock.now())))
    clock.call_at(0.3, lambda: seen.append(("c", clock.now())))   # same time: in order given
    clock.sleep(0.2)
    assert seen == [("a", 0.1)] and clock.now() == pytest.approx(0.2)
    clock.sleep(0.5)
    assert seen == [("a", 0.1), ("b", 0.3), ("c", 0.3)]
    assert clock.now() == pytest.approx(0.7)


def test_an_event_can_schedule_the_next_and_watchers_run_after_each():
    clock = SimClock()
    ticks, watched = [], []

    def tick():
        ticks.append(round(clock.now(), 9))
        clock.call_at(clock.now() + 0.04, tick)

    clock.call_at(0.0, tick)
    clock.add_watcher(lambda: watched.append(round(clock.now(), 9)))
    clock.sleep(0.1)
    assert ticks == [0.0, 0.04, 0.08] and watched == ticks
    assert clock.now() == pytest.approx(0.1)


def test_without_events_a_sleep_is_one_addition():
    clock = SimClock(start=1.0)
    clock.sleep(0.25)
    assert clock.now() == 1.25
    with pytest.raises(ValueError):
        clock.sleep(-1.0)


def test_settle_calls_every_settler_and_removed_ones_not():
    clock = SimClock()
    calls = []

    def a():
        calls.append("a")

    def b():
        calls.append("b")

    clock.add_settler(a)
    clock.add_settler(b)
    clock.settle()
    clock.remove_settler(a)
    clock.settle()
    assert calls == ["a", "b", "b"]
