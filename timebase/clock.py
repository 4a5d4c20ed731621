"""The clocks. Nothing in drivers or fakes sleeps on its own: it asks its clock.

A clock is any object with ``now() -> float`` (seconds) and ``sleep(dt)`` (:class:`Clock`).
On a real bench it is :class:`RealClock` (monotonic wall time). In CI the rig runs on a
:class:`SimClock`: ``sleep(dt)`` returns at once and moves simulated time on by ``dt``, so a
full scan runs in seconds; the plant, the emulators and the drivers share that one instance.

A device that talks without being asked (the ELCOMAT's continuous output) needs two more
things of a simulated clock, both for determinism (same bytes at the same simulated times,
every run), neither of them known to a real clock:

* **Events** (:meth:`SimClock.call_at`): ``fn`` runs when the clock reaches ``t``. A sleep
  that crosses ``t`` stops there, runs ``fn`` in the sleeping thread (the clock's lock not
  held, the clock standing at ``t``), then goes on; after each event the clock's *watchers*
  (:meth:`SimClock.add_watcher`) run at the same time, so a driver can take bytes off its
  port the moment an emulator wrote them (a receive interrupt, simulated).
* **Settling** (:meth:`SimClock.settle`): a command that gets no answer leaves the writer
  unable to tell when the emulator's thread (real time) has acted on it; ``settle()`` calls
  each registered settler, which returns once its emulator has read and handled every byte
  written to it.
"""
from __future__ import annotations

import heapq
import threading
import time
from typing import Callable, Protocol


class Clock(Protocol):
    def now(self) -> float: ...

    def sleep(self, dt: float) -> None: ...


class RealClock:
    """Wall-clock time (monotonic seconds)."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, dt: float) -> None:
        if dt > 0:
            time.sleep(dt)


REAL_CLOCK = RealClock()


class SimClock:
    """Simulated time in seconds, starting at ``start``; thread-safe."""

    def __init__(self, start: float = 0.0):
        self._t = float(start)
        self._lock = threading.Lock()
        self._events: list[tuple[float, int, Callable[[], object]]] = []   # heap: (t, seq, fn)
        self._seq = 0
        self._watchers: list[Callable[[], object]] = []
        self._settlers: list[Callable[[], object]] = []

    def now(self) -> float:
        # no lock: reading one attribute is atomic, and every writer (sleep) replaces the
        # float whole under the lock; drivers take a timestamp per reading with this
        return self._t

    def sleep(self, dt: float) -> None:
        if dt != dt or dt < 0:  # NaN or negative: a caller bug, never a silent no-op
            raise ValueError(f"SimClock.sleep: bad interval {dt!r}")
        with self._lock:
            if not self._events:          # the usual case: one addition
                self._t += dt
                return
        remaining = dt
        while True:
            with self._lock:
                ev = self._events
                if not ev or ev[0][0] > self._t + remaining:
                    self._t += remaining
                    return
                t, _, fn = heapq.heappop(ev)
                if t > self._t:
                    remaining = max(0.0, remaining - (t - self._t))
                    self._t = t
                watchers = tuple(self._watchers)
            fn()                          # the clock at t, its lock free (fn may call_at)
            for w in watchers:
                w()

    advance = sleep

    def call_at(self, t: float, fn: Callable[[], object]) -> None:
        """Run ``fn()`` when a sleep brings the clock to ``t`` (at the next sleep if ``t`` has
        passed); events at one time run in the order they were given."""
        with self._lock:
            self._seq += 1
            heapq.heappush(self._events, (float(t), self._seq, fn))

    def add_watcher(self, fn: Callable[[], object]) -> None:
        """Call ``fn()`` after every event, at the event's time; it must not raise."""
        with self._lock:
            self._watchers.append(fn)

    def remove_watcher(self, fn: Callable[[], object]) -> None:
        with self._lock:
            if fn in self._watchers:
                self._watchers.remove(fn)

    def add_settler(self, fn: Callable[[], object]) -> None:
        """Register ``fn``: it returns once its emulator has handled every byte sent to it."""
        with self._lock:
            self._settlers.append(fn)

    def remove_settler(self, fn: Callable[[], object]) -> None:
        with self._lock:
            if fn in self._settlers:
                self._settlers.remove(fn)

    def settle(self) -> None:
        """Wait (real time) until every registered emulator has acted on what it was sent."""
        with self._lock:
            settlers = tuple(self._settlers)
        for fn in settlers:
            fn()
