"""A stop asked for by a signal outside a running scan (start-up, before the engine traps the
signals itself): recorded, never raised into whatever code the signal interrupts (an exception
thrown into the middle of starting the emulators' threads left them half-made). The scan
checks it at safe points: before the rig opens, once it is open, and before homing; the
engine's own trap takes it over."""
from __future__ import annotations

requested: str | None = None  # the signal's name, e.g. "SIGTERM"


class Stopped(KeyboardInterrupt):
    """A stop signal came before anything moved; exit 130 with one line."""


def request(name: str) -> None:
    """Record a stop (the first one named wins)."""
    global requested
    if requested is None:
        requested = name


def clear() -> None:
    global requested
    requested = None


def check() -> None:
    """Raise :class:`Stopped` if a stop was asked for (a safe point: nothing half-done)."""
    if requested is not None:
        raise Stopped(f"stopped by {requested}")
