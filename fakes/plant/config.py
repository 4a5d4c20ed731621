"""What a plant is built from: each axis's mechanics and sensing, the hidden geometric errors,
and the plant's configuration (see :mod:`fakes.plant`)."""
from __future__ import annotations

import math
import random
from dataclasses import dataclass, field

from fakes.resonance import Resonator

BLOCKING_FAULTS = ("stall", "limit", "disabled")
MIRROR_MODES = ("planar", "y45", "x45")


@dataclass
class AxisConfig:
    """Mechanics and sensing of one axis. Steps are motor microsteps; angles are the output's.

    Emulators may change ``max_speed``, ``accel``, ``home_speed`` and the limits of a running
    axis (``plant.axes[role].config``); a change applies from the next move. The resonance
    (``resonance_hz``, ``damping``) is fixed when the plant is built.
    """

    steps_per_rev: int = 12800            # motor microsteps per motor revolution (200 x 64)
    full_steps_per_rev: int = 200         # a lost step costs a whole electrical cycle: 4 full steps
    gear_ratio: float = 100.0             # motor revolutions per output revolution
    max_speed: float = 40_000.0           # profile cruise speed, steps/s
    accel: float = 400_000.0              # profile acceleration and stop deceleration, steps/s²
    pullout_speed: float = 60_000.0       # above this the motor loses steps, steps/s
    torque_accel: float = 1_200_000.0     # acceleration the motor torque can follow, steps/s²
    quickstop_accel: float = 1_200_000.0  # deceleration when a hard limit trips, steps/s²
    home_speed: float = 4_000.0           # final approach to the home switch, steps/s
    home_approach_steps: int = 2_000      # homing always ends moving positive over this distance
    backlash_rad: float = 20e-6           # dead band between gear output and mirror shaft, rad
    resonance_hz: float = 120.0           # mirror resonance (undamped natural frequency), Hz
    damping: float = 0.01                 # damping ratio of that resonance
    encoder_counts_per_rev: int = 2 ** 24
    encoder_noise_counts: float = 1.3     # Gaussian, RMS counts
    hard_limit_rad: float = math.radians(30.0)
    soft_min_steps: int | None = None     # None: 1 degree inside the hard limit
    soft_max_steps: int | None = None
    power_on_offset_steps: int = 0        # counter value at power-on minus the home position

    def __post_init__(self):
        for name in ("steps_per_rev", "gear_ratio", "max_speed", "accel", "pullout_speed",
                     "torque_accel", "quickstop_accel", "home_speed", "encoder_counts_per_rev",
                     "hard_limit_rad"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"AxisConfig.{name} must be a positive number, got {value!r}")
        if self.backlash_rad < 0 or self.encoder_noise_counts < 0:
            raise ValueError("AxisConfig.backlash_rad and encoder_noise_counts must be >= 0")
        soft = int((self.hard_limit_rad - math.radians(1.0)) * self.steps_per_rad)
        if self.soft_max_steps is None:
            self.soft_max_steps = soft
        if self.soft_min_steps is None:
            self.soft_min_steps = -soft
        Resonator(self.resonance_hz, self.damping)  # validates frequency and damping

    @property
    def steps_per_rad(self) -> float:
        """Motor microsteps per radian of the output shaft."""
        return self.steps_per_rev * self.gear_ratio / (2.0 * math.pi)

    @property
    def encoder_counts_per_rad(self) -> float:
        """Encoder counts per radian of the mirror shaft."""
        return self.encoder_counts_per_rev / (2.0 * math.pi)

    @property
    def cycle_steps(self) -> int:
        """Microsteps in one electrical cycle (4 full steps): the quantum of a lost step."""
        return max(1, round(4 * self.steps_per_rev / self.full_steps_per_rev))


@dataclass
class HiddenErrors:
    """Geometric errors only the truth sensor sees (rad). Tilts are two small angles each."""

    ns_zero: float = 0.0           # true angle of the ns home switch
    ew_zero: float = 0.0
    ns_encoder_zero: float = 0.0   # encoder reading offset (added to the true angle)
    ew_encoder_zero: float = 0.0
    outer_axis_tilt: tuple[float, float] = (0.0, 0.0)
    inner_axis_tilt: tuple[float, float] = (0.0, 0.0)
    normal_tilt: tuple[float, float] = (0.0, 0.0)

    @classmethod
    def draw(cls, seed, low: float = 10e-6, high: float = 50e-6) -> "HiddenErrors":
        """Errors of magnitude uniform in [low, high] rad with random signs, from ``seed``."""
        rng = random.Random(f"hidden:{seed}")

        def one() -> float:
            return rng.choice((-1.0, 1.0)) * rng.uniform(low, high)

        return cls(one(), one(), one(), one(), (one(), one()), (one(), one()), (one(), one()))


@dataclass
class PlantConfig:
    """Both axes, the mirror mode, the truth sensor's noise and the hidden errors (None: drawn)."""

    ns: AxisConfig = field(default_factory=AxisConfig)
    ew: AxisConfig = field(default_factory=AxisConfig)
    mirror: str = "planar"
    truth_noise_rad: float = 0.2e-6     # RMS per angle
    hidden: HiddenErrors | None = None

    def __post_init__(self):
        if self.mirror not in MIRROR_MODES:
            raise ValueError(f"PlantConfig.mirror must be one of {', '.join(MIRROR_MODES)}, "
                             f"got {self.mirror!r}")
