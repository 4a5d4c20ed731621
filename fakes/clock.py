"""Clocks shared by the plant and the emulators.

:class:`SimClock` is simulated time: ``sleep(dt)`` returns at once and moves time on by
``dt``, so a full scan runs in seconds. :class:`WallClock` is real (monotonic) time. Both
have the duck-typed interface drivers expect (``now()``, ``sleep(dt)``).
"""
from __future__ import annotations

import threading
import time


class SimClock:
    """Simulated time in seconds, starting at ``start``; thread-safe."""

    def __init__(self, start: float = 0.0):
        self._t = float(start)
        self._lock = threading.Lock()

    def now(self) -> float:
        # no lock: reading one attribute is atomic, and every writer (sleep) replaces the
        # float whole under the lock; drivers take a timestamp per reading with this
        return self._t

    def sleep(self, dt: float) -> None:
        if dt != dt or dt < 0:  # NaN or negative: a caller bug, never a silent no-op
            raise ValueError(f"SimClock.sleep: bad interval {dt!r}")
        with self._lock:
            self._t += dt

    advance = sleep


class WallClock:
    """Real time (monotonic seconds)."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, dt: float) -> None:
        if dt > 0:
            time.sleep(dt)
