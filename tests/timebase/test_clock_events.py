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


def test_run_until_stops_at_the_event_that_made_it_true_or_at_the_limit():
    clock = SimClock()
    got, watched = [], []
    clock.call_at(0.2, lambda: got.append("late"))
    clock.call_at(0.05, lambda: got.append("answer"))
    clock.add_watcher(lambda: watched.append(clock.now()))
    assert clock.run_until(lambda: "answer" in got, 1.0) is True
    assert clock.now() == 0.05 and got == ["answer"] and watched == [0.05]   # not later
    assert clock.run_until(lambda: False, 0.1) is False
    assert clock.now() == 0.1 and got == ["answer"]              # the limit: 0.2 not reached
    assert clock.run_until(lambda: True, 5.0) is True and clock.now() == 0.1   # already done


def test_settle_of_one_port_waits_for_its_settlers_alone():
    clock = SimClock()
    calls = []
    clock.add_settler(lambda: calls.append("elcomat"), "/dev/pts/7")
    clock.add_settler(lambda: calls.append("can"))
    clock.settle("/dev/pts/7")
    assert calls == ["elcomat"]
    clock.settle("/dev/pts/9")           # nobody registered for it: every settler
    assert calls == ["elcomat", "elcomat", "can"]


def test_a_port_is_concurrent_between_its_marks():
    clock = SimClock()
    assert not clock.concurrent("/dev/pts/7")
    clock.set_concurrent("/dev/pts/7", True)
    assert clock.concurrent("/dev/pts/7") and not clock.concurrent("/dev/pts/8")
    clock.set_concurrent("/dev/pts/7", False)
    assert not clock.concurrent("/dev/pts/7")
