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
  written to it. A settler may be registered for one port (``add_settler(fn, port)``):
  ``settle(port)`` then waits for that port's emulator alone (a writer inside a clock
  event, in another emulator's thread, must not wait for that emulator).

A client that reads two devices on two separate lines at once (the bench's split truth
read: the ELCOMAT's command on its own serial line while the encoders are read on theirs)
needs the two lines' wire times to run side by side on the one simulated time, not one
after the other. It marks its port **concurrent** (:meth:`SimClock.set_concurrent`) before
it writes: the emulator on that port then charges what it sends back as clock events (the
answer written when the clock reaches its end) instead of sleeping the clock, and the
client itself moves the clock until the answer is in (:meth:`SimClock.run_until`). A port
not so marked (any plain client blocking on its port) gets the clock moved by its
emulator, as before. The mark is set before the bytes are written and read by the emulator
after it has read them: which way an answer is charged never depends on thread scheduling.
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
        self._settlers: list[tuple[Callable[[], object], str | None]] = []
        self._concurrent: set[str] = set()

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

    def add_settler(self, fn: Callable[[], object], port: str | None = None) -> None:
        """Register ``fn``: it returns once its emulator has handled every byte sent to it;
        ``port``: the port that emulator serves (for :meth:`settle` of one port)."""
        with self._lock:
            self._settlers.append((fn, port))

    def remove_settler(self, fn: Callable[[], object]) -> None:
        with self._lock:
            self._settlers = [(f, p) for f, p in self._settlers if f != fn]

    def settle(self, port: str | None = None) -> None:
        """Wait (real time) until every registered emulator has acted on what it was sent;
        with ``port``, only the emulators registered for it (every one if none is)."""
        with self._lock:
            settlers = tuple(f for f, p in self._settlers if port is None or p == port)
            if not settlers:
                settlers = tuple(f for f, _ in self._settlers)
        for fn in settlers:
            fn()

    def set_concurrent(self, port: str, on: bool) -> None:
        """Mark ``port`` concurrent (module docstring): its emulator charges its answers as
        clock events, and the client moves the clock until they are in."""
        with self._lock:
            if on:
                self._concurrent.add(port)
            else:
                self._concurrent.discard(port)

    def concurrent(self, port: str) -> bool:
        """True while ``port`` is marked concurrent."""
        return port in self._concurrent

    def run_until(self, done: Callable[[], bool], t_end: float) -> bool:
        """Move the clock event by event (each event's watchers after it, as :meth:`sleep`
        does) until ``done()`` is true, at most to ``t_end``; returns ``done()``. The clock
        stops at the event after which ``done()`` became true, not later: a client waiting
        for an answer sees it the moment it is written."""
        while not done():
            with self._lock:
                ev = self._events
                if not ev or ev[0][0] > t_end:
                    if t_end > self._t:
                        self._t = float(t_end)
                    return bool(done())
                t, _, fn = heapq.heappop(ev)
                if t > self._t:
                    self._t = t
                watchers = tuple(self._watchers)
            fn()
            for w in watchers:
                w()
        return True
