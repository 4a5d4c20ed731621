"""The mechanism plant behind every emulator: two stepper-driven mirror axes and their optics.

Each axis (:class:`AxisPlant`) has a microstep position counter driven by a trapezoidal
velocity profile (re-targeting mid-move, decelerating stop), a stepper that loses steps when
over-driven (speed above the pull-out speed or acceleration above the torque limit), a gear
backlash dead band between motor and mirror shaft, a lightly damped mirror resonance excited by
the motor's acceleration (exact discretisation, :mod:`fakes.resonance`), an absolute encoder
on the mirror shaft (it sees backlash and resonance; resolution, hidden zero offset, seeded
Gaussian noise drawn per reading, so a seed repeats the same readings for the same calls),
a home switch and hard limits.
:class:`Plant` holds both axes, hidden geometric errors (zero offsets, axis misalignment,
mirror-normal tilt) and the truth sensor's view of the line of sight.

Time: the physics is a pure function of the commands and of time. Every accessor first
advances the state to ``clock.now()`` (under ``plant.lock``), integrating exactly across each
profile breakpoint, so the result does not depend on how often anyone looks. With a
:class:`~timebase.clock.SimClock` time only moves when someone sleeps on the clock.
``with plant.at(t):`` makes a command act at the rig-clock time ``t`` instead of now (an
emulator applying a frame at the time it reached the device, which the rig's clock may have
passed or not yet reached): every axis is advanced to ``t`` (never back: an axis already
looked at after ``t`` acts at its own time) and holds that state until the clock passes it.

Faults latch in ``ax.fault``: ``"stall"`` (inject_stall, or lost position), ``"limit"`` (hard
limit reached; the axis quick-stops), ``"disabled"`` (a move or home commanded while disabled;
``enable()`` clears it) block further moves until ``clear_fault()``. ``"soft_limit"`` (a target
outside the soft limits, rejected) does not block and is cleared by the next accepted move.

Modules: :mod:`fakes.plant.config` (what a plant is built from), :mod:`fakes.plant.profile`
(trapezoidal profiles), :mod:`fakes.plant.axis` (one axis); :class:`Plant` (both axes and the
optics) is here.
"""
from __future__ import annotations

import copy
import math
import random
import threading
from contextlib import contextmanager
from typing import Iterator

from bench.model import Mirror
from timebase.clock import SimClock
from fakes.plant.axis import AxisPlant
from fakes.plant.config import (BLOCKING_FAULTS, MIRROR_MODES, AxisConfig,  # noqa: F401
                                HiddenErrors, PlantConfig)
from fakes.plant.profile import trapezoid  # noqa: F401


class Plant:
    """Two axes ("ns" = β outer, "ew" = α inner) on one clock, with hidden geometric errors."""

    def __init__(self, config: PlantConfig | None = None, clock=None, seed: int = 0):
        self.config = config if config is not None else PlantConfig()
        self.clock = clock if clock is not None else SimClock()
        self.seed = seed
        self.lock = threading.RLock()
        self.hidden = self.config.hidden if self.config.hidden is not None else HiddenErrors.draw(seed)
        h = self.hidden
        # each axis owns a copy of its config: emulators change speeds on one axis only
        self.axes = {
            "ns": AxisPlant("ns", copy.copy(self.config.ns), self, h.ns_zero, h.ns_encoder_zero, seed),
            "ew": AxisPlant("ew", copy.copy(self.config.ew), self, h.ew_zero, h.ew_encoder_zero, seed),
        }
        # the true gimbal: the nominal mode with the hidden misalignments (index offsets are
        # the axes' own zero errors, applied to their angles)
        self.mirror = Mirror.named(self.config.mirror).perturbed(
            outer_tilt=h.outer_axis_tilt, inner_tilt=h.inner_axis_tilt, normal_tilt=h.normal_tilt)
        self._truth_rng = random.Random(f"truth:{seed}")
        self.closed = False
        self.at_time: float | None = None   # inside at(t): t (the axes' time), else None

    def now(self) -> float:
        return self.clock.now()

    @contextmanager
    def at(self, t: float) -> Iterator[None]:
        """Hold the plant's lock and run the block at rig-clock time ``t`` (see the module
        docstring): what the block commands starts at ``t``, earlier or later than now."""
        with self.lock:
            prev, self.at_time = self.at_time, float(t)
            try:
                yield
            finally:
                self.at_time = prev

    def truth(self, noise: bool = True) -> tuple[float, float]:
        """Optical scan angles (ew, ns) in rad of the true line of sight, with sensor noise."""
        with self.lock:
            beta = self.axes["ns"].angle()
            alpha = self.axes["ew"].angle()
            # the model's normal, reflected (s = e1 - 2 n n_x): a third of Forward's cost per call
            nx, ny, nz = (float(c) for c in self.mirror.normal(beta, alpha))
            sx, sy, sz = 1.0 - 2.0 * nx * nx, -2.0 * nx * ny, -2.0 * nx * nz
            ew, ns = math.atan2(sx, -sy), math.atan2(sz, -sy)
            if noise and self.config.truth_noise_rad:
                ew += self._truth_rng.gauss(0.0, self.config.truth_noise_rad)
                ns += self._truth_rng.gauss(0.0, self.config.truth_noise_rad)
            return ew, ns

    def close(self) -> None:
        """Stop both axes where they are. The plant runs no threads; nothing is left running."""
        with self.lock:
            for ax in self.axes.values():
                ax.disable()
            self.closed = True
