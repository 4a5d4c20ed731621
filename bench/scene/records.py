"""The validated records the rest of bench reads: a scene, a rig and its devices, a
calibration file; frozen dataclasses, angles in radians. Built by :mod:`bench.scene.config`
from the declared models (bench.scene.scene_schema, bench.scene.rig_schema) of the files.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from bench import model
from bench.scene.scene_schema import APPROACH_OVERSHOOT_DEG

_DEG = math.pi / 180.0
# Default mounting (docs/architecture.md §3): rows give the satellite-frame (east, north, nadir)
# components of a mirror-frame vector: east = +x, north = +z, nadir = -y. Same values as
# bench.model.DEFAULT_MOUNTING; kept as tuples so a RigConfig stays hashable and comparable.
DEFAULT_MOUNTING = ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0))

# --------------------------------------------------------------------------- dataclasses

@dataclass(frozen=True)
class Region:
    """What a scene looks at. Angles in radians.

    kind: "box" (ew_min..ew_max, ns_min..ns_max optical angles), "full_disk", "sector"
    (lat_min..lat_max, lon_min..lon_max geodetic), "point" (ew, ns), "grid" (n_ew x n_ns
    points spanning the box, one frame centred on each).
    """

    kind: str
    ew_min: float | None = None
    ew_max: float | None = None
    ns_min: float | None = None
    ns_max: float | None = None
    lat_min: float | None = None
    lat_max: float | None = None
    lon_min: float | None = None
    lon_max: float | None = None
    ew: float | None = None
    ns: float | None = None
    n_ew: int | None = None
    n_ns: int | None = None


@dataclass(frozen=True)
class Settle:
    """Settle rule: a fixed dwell (s), or encoder-stable within ``counts`` for ``dwell_s``
    with a ``timeout_s``."""

    kind: str = "dwell"
    dwell_s: float = 0.0
    counts: int | None = None
    timeout_s: float | None = None


@dataclass(frozen=True)
class LostSteps:
    """When encoder and commanded position disagree by more than ``threshold_counts``."""

    threshold_counts: int = 400
    action: str = "abort"


@dataclass(frozen=True)
class Criteria:
    """Acceptance criteria; None means not checked. Pointing errors in µrad, time in s."""

    max_urad: float | None = None
    rms_urad: float | None = None
    p9973_urad: float | None = None
    max_rotation_urad: float | None = None
    max_frame_time_s: float | None = None
    max_cross_scan_urad: float | None = None   # sweeps: per frame window
    max_along_scan_urad: float | None = None
    max_smear_urad: float | None = None


@dataclass(frozen=True)
class Scene:
    """A validated scene. Angles in radians (``frame_ew``, ``space_looks``, ``sub_lon``...)."""

    path: str
    name: str
    mirror: Any
    mirror_mode: str
    region: Region
    sub_lon: float | None
    frame_ew: float
    frame_ns: float
    overlap: float
    pattern: str
    settle: Settle
    repeats: int
    space_looks: tuple[tuple[float, float], ...]
    lost_steps: LostSteps
    criteria: Criteria
    output_stem: str
    description: str = ""
    calibration: Any = None  # CalibrationFile (below) when [mirror] calibration is given
    approach: str = "direct"  # final approach to each target: "direct" | "positive" | "negative"
    approach_overshoot: float = APPROACH_OVERSHOOT_DEG * _DEG  # mechanical, rad
    # continuous sweeps (pattern "sweep"): optical rad/s (None: the default, from the rig's
    # E/W axis, bench.scene.sweep), encoder samples per second, frame window (None: one frame
    # width's crossing time)
    rate: float | None = None
    sample_hz: float = 50.0
    integration_s: float | None = None

    @property
    def geostationary(self) -> bool:
        """True when the scene has a sub-satellite longitude (Earth points are defined)."""
        return self.sub_lon is not None


@dataclass(frozen=True)
class AxisConfig:
    """One stepper axis. ``home`` is the mechanical angle (rad) at step 0; motion in steps."""

    driver: str
    params: dict
    steps_per_rev: float
    gear_ratio: float
    soft_limits: tuple[float, float]
    home: float = 0.0
    max_speed: float = 40_000.0     # steps/s
    accel: float = 400_000.0        # steps/s^2
    resonance_hz: float = 120.0     # mirror resonance on this axis (undamped natural frequency)
    damping_ratio: float = 0.01     # ... and its damping ratio (the planner's settle model)
    home_speed: float = 4_000.0     # homing's final approach to the switch: speed, steps/s
    home_approach_steps: int = 2_000  # ... and length (the ring homing leaves), steps

    @property
    def steps_per_rad(self) -> float:
        """Motor steps per radian of mechanical mirror angle."""
        return self.steps_per_rev * self.gear_ratio / (2.0 * math.pi)

    def to_steps(self, angle):
        """Mechanical angle (rad, scalar or array) -> nearest absolute step count."""
        import numpy as np

        s = np.rint((np.asarray(angle, dtype=float) - self.home) * self.steps_per_rad)
        return int(s) if s.ndim == 0 else s.astype(np.int64)

    def to_angle(self, steps):
        """Absolute step count -> mechanical angle (rad)."""
        import numpy as np

        return np.asarray(steps, dtype=float) / self.steps_per_rad + self.home


@dataclass(frozen=True)
class EncoderConfig:
    """An encoder on a mirror axis: angle = (counts - zero_counts) / counts_per_rad."""

    driver: str
    params: dict
    counts_per_rad: float
    zero_counts: int = 0
    noise_counts: float = 1.3   # reading noise, RMS counts (the planner's settle model)

    def to_angle(self, counts):
        """Encoder counts -> mechanical angle (rad)."""
        import numpy as np

        return (np.asarray(counts, dtype=float) - self.zero_counts) / self.counts_per_rad

    def to_counts(self, angle):
        """Mechanical angle (rad) -> nearest encoder count."""
        import numpy as np

        c = np.rint(np.asarray(angle, dtype=float) * self.counts_per_rad) + self.zero_counts
        return int(c) if c.ndim == 0 else c.astype(np.int64)


@dataclass(frozen=True)
class TruthConfig:
    """The optical truth sensor (driver name and its parameters)."""

    driver: str
    params: dict


@dataclass(frozen=True)
class RigConfig:
    """A validated rig: axes and encoders keyed "ns"/"ew", optional truth sensor."""

    path: str
    name: str
    simulated: bool
    seed: int
    clock: str
    axes: dict
    encoders: dict
    truth: TruthConfig | None
    faults: dict = field(default_factory=dict)
    bus: str = "tcp"                 # simulated Modbus transport: "tcp" | "rtu"
    sim_mirror: str = "planar"       # the simulated plant's mirror mode
    frame_overhead_s: float = 0.0    # planner's per-frame controller + I/O time on the rig clock
    settle_estimate_s: float | None = None  # override of the planner's encoder-settle model
    mounting_deg: tuple = (0.0, 0.0, 0.0)  # [roll, pitch, yaw] of the imager on the satellite
    mounting: tuple = DEFAULT_MOUNTING       # 3x3 rows: mirror vector -> (east, north, nadir)


def mounting_matrix(roll: float, pitch: float, yaw: float) -> tuple:
    """Mounting (3x3 tuple rows: mirror-frame vector -> satellite (east, north, nadir)) for
    rotations in rad: R = Rz(yaw) Ry(pitch) Rx(roll) about the satellite's (east, north,
    nadir) axes, mounting = R @ DEFAULT_MOUNTING; all zero gives DEFAULT_MOUNTING itself."""
    if roll == 0.0 and pitch == 0.0 and yaw == 0.0:
        return DEFAULT_MOUNTING
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rx = ((1.0, 0.0, 0.0), (0.0, cr, -sr), (0.0, sr, cr))
    ry = ((cp, 0.0, sp), (0.0, 1.0, 0.0), (-sp, 0.0, cp))
    rz = ((cy, -sy, 0.0), (sy, cy, 0.0), (0.0, 0.0, 1.0))

    def mul(a, b):
        return tuple(tuple(sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3))
                     for i in range(3))

    return mul(mul(mul(rz, ry), rx), DEFAULT_MOUNTING)


# --------------------------------------------------------------------------- calibration files
# (written by bench.analysis.calibrate; read with the scenes that name them)

@dataclass(frozen=True)
class CalibrationFile:
    """A loaded calibration file: the gimbal (commanded frame), the nominal mode it was fitted
    on (the simulated plant's mode), the file's SHA-256, its provenance table, the mean
    encoder-minus-commanded angle of its run (rad, ns/beta, ew/alpha; None when the file
    does not say) and the rig it was fitted on (:func:`bench.analysis.calibrate.rig_identity` and its SHA-256 as
    recorded; None in files written before calibrations recorded it, or by hand)."""

    path: str
    mirror: "model.Mirror"
    nominal: str
    sha256: str
    provenance: dict
    encoder_minus_commanded: tuple[float, float] | None = None
    rig_identity: dict | None = None
    rig_sha256: str | None = None

    @property
    def encoder_mirror(self) -> "model.Mirror":
        """The same gimbal for encoder angles: index offsets in the encoder frame (the
        commanded-frame ones less the encoder-minus-commanded angle). A file that does not
        give that angle takes the two frames as one."""
        if self.encoder_minus_commanded is None:
            return self.mirror
        m, (d_b, d_a) = self.mirror, self.encoder_minus_commanded
        return model.Mirror(m.outer_axis, m.inner_axis, m.rest_normal, beta0=m.beta0 - d_b,
                      alpha0=m.alpha0 - d_a)


