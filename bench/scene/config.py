"""Scenes and rigs: TOML files (standard-library ``tomllib``) loaded into frozen dataclasses.

Files use degrees and seconds with the unit in the key name (``ew_deg``, ``dwell_s``,
``max_urad``); the API holds radians. Every problem is an :class:`bench.errors.InputError`
with ``where="<file>:<dotted.key>"`` and a one-line message saying what is wrong and what is
expected. Unknown keys are errors with a did-you-mean; NaN, inf and wrong types are rejected.
"""
from __future__ import annotations

import difflib
import hashlib
import math
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.errors import InputError
from drivers import files
from tomllib import loads as tomllib_loads
from bench import model
from bench.model import earth as _earth
from bench.model.roles import AXIS_ROLES as ROLES, DEVICE_ROLES

# The seed instrument's optical field: 21 deg (N/S) x 23 deg (E/W).
FIELD_EW_DEG = 23.0
FIELD_NS_DEG = 21.0
# Earth and orbit (WGS84, geostationary radius), km: the model's own constants.
EARTH_A_KM = _earth.WGS84_A / 1000.0
EARTH_F = _earth.WGS84_F
GEO_RADIUS_KM = _earth.GEO_RADIUS / 1000.0  # WGS84 a + 35 786.023 km (the GOES-R fixed grid)
MAX_FRAMES = 100_000
# Unidirectional approach: default overshoot past the target (mechanical deg, ~87 µrad: well
# above a stepper gear's backlash of tens of µrad, a short extra move)
APPROACH_OVERSHOOT_DEG = 0.005
# Default mounting (docs/architecture.md §3): rows give the satellite-frame (east, north, nadir)
# components of a mirror-frame vector: east = +x, north = +z, nadir = -y. Same values as
# bench.model.DEFAULT_MOUNTING; kept as tuples so a RigConfig stays hashable and comparable.
DEFAULT_MOUNTING = ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0))
MAX_MOUNTING_DEG = 10.0  # a mounting rotation is a small correction of the default
APPROACH_OVERSHOOT_MAX_DEG = 0.5

_REQUIRED = object()
_DEG = math.pi / 180.0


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


# --------------------------------------------------------------------------- validation

def _kind_of(v) -> str:
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, int):
        return "an integer"
    if isinstance(v, float):
        return "a number"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, list):
        return "an array"
    if isinstance(v, dict):
        return "a table"
    return type(v).__name__


def _show(v) -> str:
    if isinstance(v, str):
        return f'"{v}" (a string)'
    if isinstance(v, bool):
        return f"{str(v).lower()} (a boolean)"
    if isinstance(v, (list, dict)):
        return _kind_of(v)
    return repr(v)


def _one_line(text: str) -> str:
    """``text`` with line breaks and other unprintable characters backslash-escaped."""
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii")
                   for c in text)


def _fmt(x: float) -> str:
    return f"{x:g}"


class _Table:
    """One TOML table under validation: typed getters, then ``done()`` rejects leftovers."""

    def __init__(self, path: str, prefix: str, data: dict):
        self.path, self.prefix, self.data = path, prefix, data
        self.used: set[str] = set()

    def where(self, key: str | None = None) -> str:
        dotted = ".".join(p for p in (self.prefix, key) if p)
        return f"{self.path}:{dotted}" if dotted else self.path

    def fail(self, key: str | None, message: str):
        # keys and values come from the file: escape what would break the one-line message
        raise InputError(_one_line(message), _one_line(self.where(key)))

    def has(self, key: str) -> bool:
        return key in self.data

    def _raw(self, key: str, default):
        self.used.add(key)
        if key not in self.data:
            if default is _REQUIRED:
                self.fail(key, "required key is missing")
            return default, False
        return self.data[key], True

    def number(self, key, default=_REQUIRED, *, lo=None, hi=None, lo_open=False, hi_open=False,
               integer=False):
        """A finite number (float or int; ``integer`` demands an int) within the bounds."""
        v, present = self._raw(key, default)
        if not present:
            return v
        return self.check_number(key, v, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open,
                                 integer=integer)

    def check_number(self, key, v, *, lo=None, hi=None, lo_open=False, hi_open=False,
                     integer=False):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            self.fail(key, f"must be {'an integer' if integer else 'a number'}, got {_show(v)}")
        if isinstance(v, float) and not math.isfinite(v):
            self.fail(key, f"must be a finite number, got {v!r}")
        if isinstance(v, float) and v != 0.0 and abs(v) < sys.float_info.min:
            self.fail(key, f"must not be a denormal number (0 < |x| < {sys.float_info.min:.3g}), "
                           f"got {v!r}")
        if integer and not isinstance(v, int):
            self.fail(key, f"must be an integer, got {v!r}")
        bad = (lo is not None and (v <= lo if lo_open else v < lo)) or \
              (hi is not None and (v >= hi if hi_open else v > hi))
        if bad:
            if lo is not None and hi is not None:
                rng = f"{'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}{')' if hi_open else ']'}"
                self.fail(key, f"must be in {rng}, got {_fmt(v)}")
            if lo is not None:
                self.fail(key, f"must be {'>' if lo_open else '>='} {_fmt(lo)}, got {_fmt(v)}")
            self.fail(key, f"must be {'<' if hi_open else '<='} {_fmt(hi)}, got {_fmt(v)}")
        return int(v) if integer else float(v)

    def string(self, key, default=_REQUIRED, *, choices=None):
        v, present = self._raw(key, default)
        if not present:
            return v
        if not isinstance(v, str):
            self.fail(key, f"must be a string, got {_show(v)}")
        if choices is not None and v not in choices:
            hint = difflib.get_close_matches(v, choices, n=1)
            extra = f"; did you mean '{hint[0]}'?" if hint else ""
            self.fail(key, f"must be one of {', '.join(repr(c) for c in choices)}, got '{v}'{extra}")
        return v

    def boolean(self, key, default=_REQUIRED):
        v, present = self._raw(key, default)
        if present and not isinstance(v, bool):
            self.fail(key, f"must be true or false, got {_show(v)}")
        return v

    def table(self, key, *, required=False) -> "_Table":
        v, present = self._raw(key, _REQUIRED if required else {})
        if present and not isinstance(v, dict):
            self.fail(key, f"must be a table, got {_show(v)}")
        prefix = ".".join(p for p in (self.prefix, key) if p)
        return _Table(self.path, prefix, v)

    def raw_table(self, key) -> dict:
        """A free-form table handed on verbatim (driver parameters)."""
        t = self.table(key)
        t.used.update(t.data)
        return dict(t.data)

    def pair(self, key, default=_REQUIRED, **bounds) -> tuple[float, float] | None:
        v, present = self._raw(key, default)
        if not present:
            return v
        if not isinstance(v, list) or len(v) != 2:
            self.fail(key, f"must be an array of two numbers, got {_show(v)}")
        return tuple(self.check_number(key, x, **bounds) for x in v)

    def pairs(self, key, **bounds) -> list[tuple[float, float]]:
        v, present = self._raw(key, [])
        if not present:
            return []
        if not isinstance(v, list):
            self.fail(key, f"must be an array of [ew, ns] pairs, got {_show(v)}")
        out = []
        for i, p in enumerate(v):
            k = f"{key}[{i}]"
            if not isinstance(p, list) or len(p) != 2:
                self.fail(k, f"must be an array of two numbers, got {_show(p)}")
            out.append(tuple(self.check_number(k, x, **bounds) for x in p))
        return out

    def vector3(self, key) -> tuple[float, float, float]:
        v, present = self._raw(key, _REQUIRED)
        if not isinstance(v, list) or len(v) != 3:
            self.fail(key, f"must be an array of three numbers, got {_show(v)}")
        vec = tuple(self.check_number(key, x) for x in v)
        if math.hypot(*vec) < 1e-12:
            self.fail(key, "must be a non-zero vector")
        return vec

    def done(self, allowed_extra: tuple[str, ...] = ()):
        """Reject keys nobody asked for, suggesting the closest known key."""
        for key in self.data:
            if key in self.used:
                continue
            known = sorted(self.used | set(allowed_extra))
            hint = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
            extra = f"; did you mean '{hint[0]}'?" if hint else f"; known keys: {', '.join(known)}"
            self.fail(key, "unknown key" + extra)


def _read_toml(path) -> tuple[str, dict]:
    """(name, data) of a TOML input file, read with a size bound (drivers.files)."""
    name = str(path)
    try:
        return name, files.load_toml(path)
    except files.FileProblem as exc:
        raise InputError(str(exc), f"{name}:{exc.line}" if exc.line else name) from None


def input_text(path) -> str:
    """The text of an input file (a scene or rig the run log records), read with the same
    bound as when it was parsed (drivers.files); InputError naming the file."""
    try:
        return files.read_text(path)
    except files.FileProblem as exc:
        raise InputError(str(exc), f"{path}:{exc.line}" if exc.line else str(path)) from None


def _parse_toml(text: str, name: str) -> dict:
    """``text`` parsed as TOML; a syntax error is an InputError naming ``name`` and the line."""
    try:
        return files.parse_toml(text)
    except files.FileProblem as exc:
        raise InputError(str(exc), f"{name}:{exc.line}" if exc.line else name) from None


# --------------------------------------------------------------------------- scenes

_STEM = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
DISK_RADIUS_DEG = math.degrees(math.asin(EARTH_A_KM / GEO_RADIUS_KM))


def _mirror_from(t: _Table):
    mode = t.string("mode", "planar", choices=("planar", "y45", "x45", "general"))
    if mode == "general":
        outer = t.vector3("outer_axis")
        inner = t.vector3("inner_axis")
        normal = t.vector3("rest_normal")
        beta0 = t.number("beta0_deg", 0.0, lo=-10.0, hi=10.0)
        alpha0 = t.number("alpha0_deg", 0.0, lo=-10.0, hi=10.0)
        t.done()
        try:
            return model.Mirror(outer, inner, normal, beta0=beta0 * _DEG,
                                alpha0=alpha0 * _DEG), mode
        except InputError as exc:
            t.fail(None, f"not a valid gimbal: {exc.message}")
    t.done()
    return getattr(model.Mirror, mode)(), mode


def mirror_from_table(data: dict, where: str):
    """(Mirror, mode) of a parsed scene ``[mirror]`` table; errors name ``where``."""
    if not isinstance(data, dict):
        raise InputError("[mirror] must be a table", where)
    return _mirror_from(_Table(where, "mirror", data))


# --------------------------------------------------------------------------- calibration files
# (written by bench.analysis.calibrate; read here with the scenes that name them)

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


# largest encoder-minus-commanded angle a calibration file may give (µrad): 10 degrees
_MAX_EMC_URAD = math.radians(10.0) * 1e6


def load_calibration(path) -> CalibrationFile:
    """Load and validate a calibration file; errors name the file and key (InputError)."""
    name, data = _read_toml(path)
    top = _Table(name, "", data)
    mt = top.table("mirror", required=True)
    if mt.data.get("mode") != "general":
        mt.fail("mode", f'must be "general" in a calibration file, got {mt.data.get("mode")!r}')
    mirror, _ = _mirror_from(mt)
    ct = top.table("calibration", required=True)
    nominal = ct.string("nominal_mode", choices=("planar", "y45", "x45", "general"))
    emc = None
    if ct.has("encoder_minus_commanded_urad"):
        et = ct.table("encoder_minus_commanded_urad")
        emc = tuple(et.number(k, lo=-_MAX_EMC_URAD, hi=_MAX_EMC_URAD) / 1e6 for k in ("ns", "ew"))
        et.done()
    identity = sha = None
    if ct.has("rig_identity") or ct.has("rig_sha256"):
        sha = ct.string("rig_sha256")
        if not re.fullmatch(r"[0-9a-f]{64}", sha):
            ct.fail("rig_sha256", f"must be 64 lower-case hex digits, got {sha!r}")
        rt = ct.table("rig_identity", required=True)
        for k, v in rt.data.items():
            if not isinstance(v, (str, int, float, bool, list)):
                rt.fail(k, f"must be a plain value, got a {type(v).__name__}")
        identity = dict(rt.data)
    provenance = dict(ct.data)  # free-form record of the fit: not validated
    ct.used.update(ct.data)
    ct.done()
    top.done()
    sha_file = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return CalibrationFile(str(path), mirror, nominal, sha_file, provenance, emc, identity, sha)



def _calibration_from(t: _Table):
    """``[mirror] calibration = "cal.toml"`` (relative to the scene file): the gimbal that
    `bench calibrate` fitted; no other mirror key but ``mode = "general"`` may be given."""
    rel = t.string("calibration")
    for key in t.data:
        if key == "mode" and t.data[key] == "general":
            t.used.add(key)
        elif key != "calibration":
            t.fail(key, "cannot be given with calibration (the calibration file sets the gimbal)")
    path = Path(rel) if Path(rel).is_absolute() else Path(t.path).parent / rel
    if not path.is_file():
        t.fail("calibration", f"no such file {str(path)!r}")
    try:
        return load_calibration(path)
    except InputError as exc:
        t.fail("calibration", str(exc))


def _region_from(t: _Table) -> tuple[Region, float | None]:
    kind = t.string("kind", choices=("box", "full_disk", "sector", "point", "grid"))
    half_ew, half_ns = FIELD_EW_DEG / 2, FIELD_NS_DEG / 2
    need_geo = kind in ("full_disk", "sector")
    sub = t.number("sub_lon_deg", _REQUIRED if need_geo else None, lo=-180.0, hi=180.0)
    sub_lon = None if sub is None else sub * _DEG
    r = lambda d: d * _DEG  # noqa: E731
    if kind in ("box", "grid"):
        ew_min = t.number("ew_min_deg", lo=-89.0, hi=89.0)
        ew_max = t.number("ew_max_deg", lo=-89.0, hi=89.0)
        ns_min = t.number("ns_min_deg", lo=-89.0, hi=89.0)
        ns_max = t.number("ns_max_deg", lo=-89.0, hi=89.0)
        strict = kind == "box"
        if ew_max < ew_min or (strict and ew_max == ew_min):
            t.fail("ew_max_deg", f"must be {'>' if strict else '>='} ew_min_deg ({_fmt(ew_min)}), got {_fmt(ew_max)}")
        if ns_max < ns_min or (strict and ns_max == ns_min):
            t.fail("ns_max_deg", f"must be {'>' if strict else '>='} ns_min_deg ({_fmt(ns_min)}), got {_fmt(ns_max)}")
        n_ew = n_ns = None
        if kind == "grid":
            n_ew = t.number("points_ew", lo=1, hi=MAX_FRAMES, integer=True)
            n_ns = t.number("points_ns", lo=1, hi=MAX_FRAMES, integer=True)
            if n_ew * n_ns > MAX_FRAMES:
                t.fail("points_ns", f"grid of {n_ew} x {n_ns} = {n_ew * n_ns} points exceeds the limit of {MAX_FRAMES}")
        t.done()
        return Region(kind, ew_min=r(ew_min), ew_max=r(ew_max), ns_min=r(ns_min),
                      ns_max=r(ns_max), n_ew=n_ew, n_ns=n_ns), sub_lon
    if kind == "sector":
        lat_min = t.number("lat_min_deg", lo=-90.0, hi=90.0)
        lat_max = t.number("lat_max_deg", lo=-90.0, hi=90.0)
        lon_min = t.number("lon_min_deg", lo=-180.0, hi=180.0)
        lon_max = t.number("lon_max_deg", lo=-180.0, hi=180.0)
        if lat_max <= lat_min:
            t.fail("lat_max_deg", f"must be > lat_min_deg ({_fmt(lat_min)}), got {_fmt(lat_max)}")
        if lon_max == lon_min:
            t.fail("lon_max_deg", f"must differ from lon_min_deg ({_fmt(lon_min)})")
        if lon_max < lon_min:  # the sector crosses the antimeridian (e.g. 170 .. -170)
            lon_max += 360.0
        t.done()
        return Region(kind, lat_min=r(lat_min), lat_max=r(lat_max), lon_min=r(lon_min),
                      lon_max=r(lon_max)), sub_lon
    if kind == "point":
        ew = t.number("ew_deg", lo=-half_ew, hi=half_ew)
        ns = t.number("ns_deg", lo=-half_ns, hi=half_ns)
        t.done()
        return Region(kind, ew=r(ew), ns=r(ns)), sub_lon
    t.done()
    return Region(kind), sub_lon


def load_scene(path) -> Scene:
    """Load and validate a scene TOML file (degrees in the file, radians in the result)."""
    return _scene_from(*_read_toml(path))


def scene_from_text(text: str, path) -> Scene:
    """A scene from its TOML ``text`` as if it were the file ``path`` (errors name it, and a
    relative ``[mirror] calibration`` is found beside it): a run log's stored scene."""
    return _scene_from(str(path), _parse_toml(text, str(path)))


def _scene_from(name: str, data: dict) -> Scene:
    top = _Table(name, "", data)
    scene_name = top.string("name", Path(name).stem)
    description = top.string("description", "")
    mt = top.table("mirror")
    cal = _calibration_from(mt) if mt.has("calibration") else None
    mirror, mode = (cal.mirror, "general") if cal is not None else _mirror_from(mt)
    region, sub_lon = _region_from(top.table("region", required=True))

    ft = top.table("frame", required=True)
    frame_ew = ft.number("ew_deg", lo=0.0, hi=FIELD_EW_DEG, lo_open=True)
    frame_ns = ft.number("ns_deg", lo=0.0, hi=FIELD_NS_DEG, lo_open=True)
    overlap = ft.number("overlap", 0.0, lo=0.0, hi=0.5, hi_open=True)
    ft.done()

    st = top.table("scan")
    pattern = st.string("pattern", "serpentine", choices=("serpentine", "sweep"))
    repeats = st.number("repeats", 1, lo=1, hi=MAX_FRAMES, integer=True)
    looks = st.pairs("space_looks_deg", lo=-45.0, hi=45.0)
    approach = st.string("approach", "direct", choices=("direct", "positive", "negative"))
    overshoot = st.number("approach_overshoot_deg", APPROACH_OVERSHOOT_DEG, lo=0.0,
                          hi=APPROACH_OVERSHOOT_MAX_DEG, lo_open=True)
    if approach == "direct" and st.has("approach_overshoot_deg"):
        st.fail("approach_overshoot_deg", 'has no effect with approach = "direct"; '
                'set approach = "positive" or "negative"')
    st.done()

    se = top.table("settle")
    skind = se.string("kind", "dwell", choices=("dwell", "encoder"))
    if skind == "dwell":
        settle = Settle("dwell", dwell_s=se.number("dwell_s", 0.0, lo=0.0, hi=60.0))
    else:
        counts = se.number("counts", lo=0, hi=1_000_000, integer=True)
        timeout = se.number("timeout_s", lo=0.0, hi=60.0, lo_open=True)
        dwell = se.number("dwell_s", 0.0, lo=0.0, hi=60.0)
        if dwell > timeout:
            se.fail("dwell_s", f"must be <= timeout_s ({_fmt(timeout)}), got {_fmt(dwell)}")
        settle = Settle("encoder", dwell_s=dwell, counts=counts, timeout_s=timeout)
    se.done()

    ls = top.table("lost_steps")
    lost = LostSteps(ls.number("threshold_counts", 400, lo=1, hi=10**9, integer=True),
                     ls.string("action", "abort", choices=("abort", "rehome")))
    ls.done()

    ct = top.table("criteria")
    # Angles up to pi rad (3.1e6 µrad: beyond it an angle between two lines of sight cannot
    # go, so a larger limit is no limit); a frame time up to an hour.
    crit = Criteria(**{k: ct.number(k, None, lo=0.0, lo_open=True,
                                    hi=3600.0 if k.endswith("_s") else CRITERION_MAX_URAD)
                       for k in ("max_urad", "rms_urad", "p9973_urad", "max_rotation_urad",
                                 "max_frame_time_s")})
    ct.done()

    ot = top.table("output")
    stem = ot.string("stem", scene_name)
    if not _STEM.match(stem) or ".." in stem:
        ot.fail("stem" if ot.has("stem") else None,
                f"must be a plain file stem (letters, digits, '_', '-', '.'; no folders), got '{stem}'")
    ot.done()
    top.done()

    scene = Scene(path=name, name=scene_name, mirror=mirror, mirror_mode=mode, region=region,
                  sub_lon=sub_lon, frame_ew=frame_ew * _DEG, frame_ns=frame_ns * _DEG,
                  overlap=overlap, pattern=pattern, settle=settle, repeats=repeats,
                  space_looks=tuple((a * _DEG, b * _DEG) for a, b in looks),
                  lost_steps=lost, criteria=crit, output_stem=stem, description=description,
                  calibration=cal, approach=approach, approach_overshoot=overshoot * _DEG)
    _check_grid_size(scene)
    return scene


CRITERION_MAX_URAD = math.pi * 1e6


def _check_grid_size(scene: Scene) -> None:
    """Refuse absurd plans before any planning: count every dimension (the region's frames,
    estimated from its bounding box in optical angles, sectors bounded by the Earth disk; the
    space looks; the repeats) before anything is allocated."""
    reg = scene.region
    if reg.kind in ("point", "grid"):
        n = 1 if reg.kind == "point" else reg.n_ew * reg.n_ns
    else:
        if reg.kind == "box":
            w, h = reg.ew_max - reg.ew_min, reg.ns_max - reg.ns_min
        else:
            w = h = 2 * DISK_RADIUS_DEG * _DEG
        n = estimate_frames(w, h, scene.frame_ew, scene.frame_ns, scene.overlap)
    looks = len(scene.space_looks)
    total = (n + looks) * scene.repeats
    if total > MAX_FRAMES:
        per = f"({_count(n)} + {looks} space looks)" if looks else _count(n)
        raise InputError(f"plan would have about {_count(total)} frames ({per} x "
                         f"{scene.repeats} repeats), more than the limit of {MAX_FRAMES}; use "
                         f"larger frames, a smaller region, fewer repeats or space looks",
                         f"{scene.path}:frame")


def _count(n: int) -> str:
    """A frame count as people read it: digits up to a trillion, then a power of ten."""
    return str(n) if n < 10 ** 12 else f"{float(n):.3g}"


def frames_along(width, frame, step) -> int:
    """Frames ``frame`` wide, centres ``step`` apart, that cover ``width`` (rad) on one axis."""
    return max(1, math.ceil(max(0.0, width - frame) / step - 1e-9) + 1)


def estimate_frames(width, height, frame_ew, frame_ns, overlap) -> int:
    """Frames of a regular grid covering a width x height box (rad) at the given overlap."""
    return (frames_along(width, frame_ew, frame_ew * (1 - overlap))
            * frames_along(height, frame_ns, frame_ns * (1 - overlap)))


# --------------------------------------------------------------------------- rigs

INT32_MAX = 2 ** 31 - 1
# A stepper loses steps in whole electrical cycles: 4 full steps of a 200 full-step/rev
# (1.8 deg) motor, 1/50 of a motor revolution whatever the microstepping.
STEP_CYCLES_PER_REV = 50

DEFAULT_RIG_NAME = "<default simulated rig>"  # the path of the rig load_rig(None) gives
# The default simulated rig: one file, shipped with the package (rigs/sim.toml is a link to it),
# read once here so that `bench` works from any directory.
DEFAULT_RIG_FILE = Path(__file__).with_name("default_rig.toml")
DEFAULT_RIG: dict = files.load_toml(DEFAULT_RIG_FILE)


def _axis_from(t: _Table) -> AxisConfig:
    driver = _driver_name(t, "axis")
    spr = t.number("steps_per_rev", lo=0.0, hi=1e9, lo_open=True)
    gear = t.number("gear_ratio", 1.0, lo=0.0, hi=1e6, lo_open=True)
    lim = t.pair("soft_limits_deg", lo=-180.0, hi=180.0)
    if lim[1] <= lim[0]:
        t.fail("soft_limits_deg", f"must be [low, high] with low < high, got [{_fmt(lim[0])}, {_fmt(lim[1])}]")
    home = t.number("home_deg", 0.0, lo=-180.0, hi=180.0)
    if not lim[0] <= home <= lim[1]:  # step 0 is home: the axis could not stand there
        t.fail("home_deg", f"must be within soft_limits_deg [{_fmt(lim[0])}, {_fmt(lim[1])}], "
                           f"got {_fmt(home)}")
    vmax = t.number("max_speed_steps_s", 40_000.0, lo=0.0, hi=1e9, lo_open=True)
    acc = t.number("accel_steps_s2", 400_000.0, lo=0.0, hi=1e12, lo_open=True)
    f_res = t.number("resonance_hz", 120.0, lo=0.0, hi=1e6, lo_open=True)
    zeta = t.number("damping_ratio", 0.01, lo=0.0, hi=1.0, hi_open=True)
    v_home = t.number("home_speed_steps_s", 4_000.0, lo=0.0, hi=1e9, lo_open=True)
    d_home = t.number("home_approach_steps", 2_000, lo=1, hi=10**9, integer=True)
    params = t.raw_table("params")
    t.done()
    # every target within the soft limits is an absolute step count the drives hold in a
    # signed 32-bit register (CiA 402 target position, Modbus drive position, Zaber ASCII)
    per_deg = spr * gear / 360.0
    worst = max(abs(lim[0] - home), abs(lim[1] - home)) * per_deg
    if worst > INT32_MAX:
        t.fail("steps_per_rev", f"{_fmt(spr)} steps/rev x gear {_fmt(gear)} puts the soft limits "
               f"[{_fmt(lim[0])}, {_fmt(lim[1])}] deg {worst:.4g} steps from home, beyond the "
               f"drives' signed 32-bit position ({INT32_MAX}); use fewer microsteps or narrower limits")
    return AxisConfig(driver, params, spr, gear, (lim[0] * _DEG, lim[1] * _DEG), home * _DEG,
                      vmax, acc, f_res, zeta, v_home, d_home)


def _encoder_from(t: _Table) -> EncoderConfig:
    driver = _driver_name(t, "encoder")
    if t.has("counts_per_rad") and t.has("counts_per_rev"):
        t.fail("counts_per_rad", "give counts_per_rad or counts_per_rev, not both")
    if t.has("counts_per_rad"):
        cpr = t.number("counts_per_rad", lo=0.0, hi=1e12, lo_open=True)
    else:
        t.used.add("counts_per_rad")  # for did-you-mean
        cpr = t.number("counts_per_rev", lo=0.0, hi=1e13, lo_open=True) / (2 * math.pi)
    zero = t.number("zero_counts", 0, lo=-(2**62), hi=2**62, integer=True)
    noise = t.number("noise_counts", 1.3, lo=0.0, hi=1e6)
    params = t.raw_table("params")
    t.done()
    return EncoderConfig(driver, params, cpr, zero, noise)


def step_cycle_counts(axis: AxisConfig, encoder: EncoderConfig) -> float:
    """Encoder counts one lost stepper cycle (4 full steps, 1/STEP_CYCLES_PER_REV of a motor
    revolution) moves the mirror by: the least slip the lost-step check can be asked to see."""
    return encoder.counts_per_rad * 2.0 * math.pi / (STEP_CYCLES_PER_REV * axis.gear_ratio)


def _check_encoder_range(path: str, role: str, axis: AxisConfig, enc: EncoderConfig,
                         per_rad: bool, simulated: bool) -> None:
    """What the encoder on ``role`` must be able to report over the axis's soft limits.

    - every count (zero_counts + angle x counts_per_rad) fits the signed 32-bit register the
      encoder drivers read;
    - zero_counts and the counts at both soft limits lie within the encoder's range: the
      signed 32-bit value (multi-turn encoders: BRITER, CiA 406), or on a simulated rig one
      revolution of counts signed about zero (the simulated encoder is single-turn, as
      fakes.plant ``encoder_counts`` wraps); beyond it the reading wraps and the bench would
      take the wrapped count for lost steps;
    - one lost stepper cycle is more than one count (else the lost-step check, |encoder -
      commanded| > threshold_counts >= 1, could never see a lost cycle).
    """
    key = "counts_per_rad" if per_rad else "counts_per_rev"
    where = lambda k: f"{path}:encoders.{role}.{k}"  # noqa: E731
    cpr = enc.counts_per_rad
    shown = _fmt(cpr if per_rad else cpr * 2 * math.pi)
    # half the range: a simulated (single-turn) encoder's revolution, at most 32 bits
    half = min(math.pi * cpr, 2.0 ** 31) if simulated else 2.0 ** 31
    what = "one revolution signed about zero" if simulated and half < 2.0 ** 31 else "signed 32 bits"
    if abs(enc.zero_counts) > half:
        raise InputError(f"must be within the encoder's range ({what}), [{-half:.0f}, "
                         f"{half:.0f}] counts, got {enc.zero_counts}", where("zero_counts"))
    lo, hi = axis.soft_limits
    at = [enc.zero_counts + a * cpr for a in (lo, hi)]
    if max(abs(c) for c in at) > INT32_MAX:
        raise InputError(f"{key} = {shown} gives counts up to {max(abs(c) for c in at):.4g} over "
                         f"axes.{role}.soft_limits_deg [{math.degrees(lo):g}, {math.degrees(hi):g}], "
                         f"beyond the encoder's signed 32-bit count ({INT32_MAX})", where(key))
    for a, c in zip((lo, hi), at):
        if abs(c) > half * (1 + 1e-12):
            raise InputError(f"{enc.zero_counts} puts the soft limit {math.degrees(a):g} deg at "
                             f"{c:.0f} counts, beyond the encoder's range [{-half:.0f}, "
                             f"{half:.0f}]: the reading would wrap there", where("zero_counts"))
    cycle = step_cycle_counts(axis, enc)
    if cycle <= 1.0:
        raise InputError(f"{key} = {shown} makes one lost stepper cycle (4 full steps, 1/"
                         f"{STEP_CYCLES_PER_REV} motor rev at gear {axis.gear_ratio:g}) "
                         f"{cycle:.3g} counts, not more than one count: lost-step detection "
                         f"could never see it", where(key))


def check_lost_step_threshold(scene: Scene, rig: RigConfig) -> None:
    """The engine calls steps lost when |encoder - commanded| > threshold_counts on an axis
    (bench.run.engine ``_measure``); a stepper loses whole cycles (:func:`step_cycle_counts`).
    A threshold of at least one cycle would let a lost cycle pass silently: InputError naming
    the scene's ``lost_steps.threshold_counts``, before any frame is planned."""
    thr = scene.lost_steps.threshold_counts
    for role in ROLES:
        cycle = step_cycle_counts(rig.axes[role], rig.encoders[role])
        if thr >= cycle:
            raise InputError(f"must be below one lost stepper cycle on the {role} axis of rig "
                             f"{rig.path} ({cycle:.4g} counts: 4 full steps at gear "
                             f"{rig.axes[role].gear_ratio:g}, encoder "
                             f"{rig.encoders[role].counts_per_rad * 2 * math.pi:g} counts/rev), "
                             f"got {thr}: steps lost would pass unseen",
                             f"{scene.path}:lost_steps.threshold_counts")


def _driver_name(t: _Table, kind: str) -> str:
    from drivers.registry import DRIVERS

    names = sorted(n for n, (_, _, k) in DRIVERS.items() if k == kind)
    return t.string("driver", choices=tuple(names))


def load_rig(path=None) -> RigConfig:
    """Load and validate a rig TOML file; ``None`` gives the default simulated rig."""
    if path is None:
        return rig_from_dict(DEFAULT_RIG, DEFAULT_RIG_NAME)
    name, data = _read_toml(path)
    return rig_from_dict(data, name)


def logged_rig(text: str, where: str):
    """The rig a run log recorded (``runs.rig_text``), parsed back: a :class:`RigConfig` from
    the rig file's TOML or the built-in rig's JSON, or the ``dataclasses.asdict`` dict of a
    rig built in code (which has no file). InputError naming ``where`` when it is neither."""
    import json

    data = None
    for parse in (tomllib_loads, json.loads):
        try:
            data = parse(text or "")
            break
        except ValueError:
            continue
    if not isinstance(data, dict):
        raise InputError("the logged rig text is neither TOML nor JSON", where)
    if "path" in data and "mounting" in data:  # dataclasses.asdict of a RigConfig
        return data
    return rig_from_dict(data, where)


def rig_hash(rig) -> str:
    """SHA-256 of a parsed rig (a :class:`RigConfig` or its ``asdict``), without its path:
    what the rig *is*, so that comments, layout and the file's name do not count."""
    import dataclasses
    import hashlib
    import json

    d = dict(rig) if isinstance(rig, dict) else dataclasses.asdict(rig)
    d.pop("path", None)
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()


def rig_from_dict(data: dict, name: str) -> RigConfig:
    """Validate a rig given as a dict (as parsed from TOML); ``name`` is used in errors."""
    top = _Table(name, "", data)
    rig_name = top.string("name", Path(name).stem)
    simulated = top.boolean("simulated", False)
    seed = top.number("seed", 0, lo=0, hi=2**63 - 1, integer=True)
    clock = top.string("clock", "sim" if simulated else "real", choices=("sim", "real"))
    bus = top.string("bus", "tcp", choices=("tcp", "rtu"))
    sim_mirror = top.string("sim_mirror", "planar", choices=("planar", "y45", "x45"))
    if not simulated and top.has("bus"):
        top.fail("bus", "only a simulated rig chooses its bus; a real rig's drivers name their ports")
    # a simulated clock does not move while a driver talks to an emulator: no per-frame
    # overhead there; a real bus costs time (a guess of 5 ms a frame unless the rig says)
    overhead = top.number("frame_overhead_s", 0.0 if clock == "sim" else 0.005, lo=0.0, hi=60.0)
    settle_est = top.number("settle_estimate_s", None, lo=0.0, hi=60.0)
    mounting_deg = _mounting_deg(top)

    at = top.table("axes", required=True)
    axes = {}
    for role in ROLES:
        axes[role] = _axis_from(at.table(role, required=True))
    at.done()
    et = top.table("encoders", required=True)
    encoders = {role: _encoder_from(et.table(role, required=True)) for role in ROLES}
    et.done()
    for role in ROLES:
        _check_encoder_range(name, role, axes[role], encoders[role],
                             et.data[role].get("counts_per_rad") is not None, simulated)
    truth = None
    if top.has("truth"):
        tt = top.table("truth")
        truth = TruthConfig(_driver_name(tt, "truth"), tt.raw_table("params"))
        tt.done()
    ft = top.table("faults")
    # [faults] "axis.ns" = {...} and [faults.axis.ns] both mean role "axis.ns"
    for group in ("axis", "encoder"):
        sub = ft.data.get(group)
        if isinstance(sub, dict) and all(isinstance(v, dict) for v in sub.values()):
            flat = {k: v for k, v in ft.data.items() if k != group}
            flat.update({f"{group}.{k}": v for k, v in sub.items()})
            ft.data = flat
    faults = {}
    from fakes.faults import KINDS

    for role in list(ft.data):
        if role not in DEVICE_ROLES:
            ft.used.update(DEVICE_ROLES)
            ft.done()  # raises: unknown key, did you mean
        rt = ft.table(role)
        faults[role] = {}
        for kind in list(rt.data):
            if kind not in KINDS:
                hint = difflib.get_close_matches(kind, KINDS, n=1)
                rt.fail(kind, "unknown fault kind" + (f"; did you mean '{hint[0]}'?" if hint
                                                      else f"; known: {', '.join(KINDS)}"))
            faults[role][kind] = rt.number(kind, lo=0.0, hi=1.0)
        rt.done()
    ft.done()
    if faults and not simulated:
        top.fail("faults", "fault injection needs a simulated rig (simulated = true)")
    top.done()
    return RigConfig(path=name, name=rig_name, simulated=simulated, seed=seed, clock=clock,
                     axes=axes, encoders=encoders, truth=truth, faults=faults, bus=bus,
                     sim_mirror=sim_mirror, frame_overhead_s=overhead,
                     settle_estimate_s=settle_est, mounting_deg=mounting_deg,
                     mounting=mounting_matrix(*(math.radians(a) for a in mounting_deg)))


def _mounting_deg(top: "_Table") -> tuple:
    """``mounting_deg = [roll, pitch, yaw]`` (deg, each within +-MAX_MOUNTING_DEG)."""
    v, present = top._raw("mounting_deg", None)
    if not present:
        return (0.0, 0.0, 0.0)
    if not isinstance(v, list) or len(v) != 3:
        top.fail("mounting_deg", f"must be an array of three numbers [roll, pitch, yaw] in "
                                 f"degrees, got {_show(v)}")
    return tuple(top.check_number("mounting_deg", x, lo=-MAX_MOUNTING_DEG, hi=MAX_MOUNTING_DEG)
                 for x in v)
