"""The one wait of the engine: poll a probe on the rig's clock until it answers, or a
deadline passes. Homing, moves and the encoder settle rule all wait through it."""
from __future__ import annotations

from typing import Callable, TypeVar

T = TypeVar("T")


def wait_for(probe: Callable[[], T | None], *, now: Callable[[], float],
             sleep: Callable[[float], None], poll_s: float, start: float, timeout_s: float,
             on_timeout: Callable[[], T], between: Callable[[], None] | None = None,
             fixed_rate: bool = False) -> T:
    """Call ``probe`` until it returns something other than None, and return that.

    Between two probes: ``on_timeout()`` is returned (or raises) once ``now() - start >=
    timeout_s``; ``between()`` runs (a stop check: it may raise); then ``sleep(poll_s)``, or
    with ``fixed_rate`` what is left of ``poll_s`` since the probe began (probes then begin
    every ``poll_s``, or back to back when a probe takes longer: a sampling rate that does
    not depend on how long the bus takes). ``probe`` may raise (a fault the polled device
    reports)."""
    while True:
        began = now() if fixed_rate else 0.0
        r = probe()
        if r is not None:
            return r
        if now() - start >= timeout_s:
            return on_timeout()
        if between is not None:
            between()
        if not fixed_rate:
            sleep(poll_s)
        else:
            left = poll_s - (now() - began)
            if left > 0:
                sleep(left)


class Standing:
    """How long axes have stood (none moving) without being where they should be."""

    __slots__ = ("since",)

    def __init__(self) -> None:
        self.since: float | None = None

    def for_s(self, moving: bool, now: float) -> float:
        """Seconds standing so far (0 while anything moves)."""
        if moving:
            self.since = None
            return 0.0
        if self.since is None:
            self.since = now
        return now - self.since
