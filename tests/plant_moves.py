"""Plant motions the tests share (``tests/`` is on the path, as for ``canclient``)."""
from __future__ import annotations


def ring_ew(plant, steps: int = 300) -> None:
    """Enable the plant's E/W axis, move it ``steps`` and wait (on the plant's clock) until it
    has arrived: from then the mirror rings at its 120 Hz resonance, so a reading taken at one
    instant differs from one taken a few ms later."""
    ax = plant.axes["ew"]
    ax.enable()
    ax.move_to(steps)
    while ax.moving:
        plant.clock.sleep(0.001)
