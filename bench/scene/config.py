"""Scenes, rigs and calibration files: TOML files (standard-library ``tomllib``) checked
against their declared models (pydantic v2, strict: bench.scene.scene_schema,
bench.scene.rig_schema, drivers.params) and loaded into the frozen dataclasses of
bench.scene.records.

Files use degrees and seconds with the unit in the key name (``ew_deg``, ``dwell_s``,
``max_urad``); the API holds radians. Every problem is an :class:`bench.errors.InputError`
with ``where="<file>:<dotted.key>"`` and a one-line message saying what is wrong and what is
expected: unknown keys with a did-you-mean, wrong types (``true`` is not 1, ``"3"`` is not 3),
NaN and inf, values out of range, a typo in a driver's params, a fault kind the device's
protocol cannot inject; all found when the file is loaded, before any port opens.
"""
from __future__ import annotations

import hashlib
import math
import re
from pathlib import Path

from tomllib import loads as tomllib_loads

from bench import model
from bench.errors import InputError
from bench.model import earth as _earth
from bench.scene import rig_schema, scene_schema
from bench.scene.records import (DEFAULT_MOUNTING, AxisConfig, CalibrationFile,  # noqa: F401
                                 Criteria, EncoderConfig, LostSteps, Region, RigConfig, Scene,
                                 Settle, TruthConfig, mounting_matrix)
from bench.scene.rig_schema import (DEVICE_ROLES, INT32_MAX, MAX_MOUNTING_DEG,  # noqa: F401
                                    ROLES, STEP_CYCLES_PER_REV, RigModel)
from bench.scene.scene_schema import (APPROACH_OVERSHOOT_DEG,  # noqa: F401
                                      APPROACH_OVERSHOOT_MAX_DEG, CRITERION_MAX_URAD,
                                      FIELD_EW_DEG, FIELD_NS_DEG, MAX_FRAMES, CalibrationModel,
                                      SceneModel)
from drivers import files
from drivers.schema import ValidationError, describe

# Earth and orbit (WGS84, geostationary radius), km: the model's own constants.
EARTH_A_KM = _earth.WGS84_A / 1000.0
EARTH_F = _earth.WGS84_F
GEO_RADIUS_KM = _earth.GEO_RADIUS / 1000.0  # WGS84 a + 35 786.023 km (the GOES-R fixed grid)
DISK_RADIUS_DEG = math.degrees(math.asin(EARTH_A_KM / GEO_RADIUS_KM))
_DEG = math.pi / 180.0
_STEM = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


def _fmt(x: float) -> str:
    return f"{x:g}"


def _where(name: str, key: str) -> str:
    return f"{name}:{key}" if key else name


def validate(schema, data, name: str, prefix: str = ""):
    """``data`` validated against the model ``schema``; the first problem an InputError
    naming ``name`` and the dotted key (under ``prefix``)."""
    try:
        return schema.model_validate(data)
    except ValidationError as exc:
        key, message = describe(exc, schema)
        raise InputError(message, _where(name, ".".join(p for p in (prefix, key) if p))) from None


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

def _gimbal(m: scene_schema.GeneralMirror, where: str):
    try:
        return model.Mirror(tuple(m.outer_axis), tuple(m.inner_axis), tuple(m.rest_normal),
                            beta0=m.beta0_deg * _DEG, alpha0=m.alpha0_deg * _DEG)
    except InputError as exc:
        raise InputError(f"not a valid gimbal: {exc.message}", where) from None


def _mirror(m, where: str):
    """(Mirror, mode) of a validated named or general mirror; errors name ``where``."""
    if isinstance(m, scene_schema.GeneralMirror):
        return _gimbal(m, where), "general"
    return getattr(model.Mirror, m.mode)(), m.mode


class _MirrorTable(scene_schema.Strict):
    mirror: scene_schema.Mirror


def mirror_from_table(data: dict, where: str):
    """(Mirror, mode) of a parsed scene ``[mirror]`` table; errors name ``where``."""
    if not isinstance(data, dict):
        raise InputError("[mirror] must be a table", where)
    m = validate(_MirrorTable, {"mirror": data}, where).mirror
    if isinstance(m, scene_schema.CalibratedMirror):
        raise InputError("a calibrated mirror is read with its calibration file",
                         f"{where}:mirror.calibration")
    return _mirror(m, f"{where}:mirror")


def load_calibration(path) -> CalibrationFile:
    """Load and validate a calibration file; errors name the file and key (InputError)."""
    name, data = _read_toml(path)
    m = validate(CalibrationModel, data, name)
    mirror = _gimbal(m.mirror, f"{name}:mirror")
    ct = m.calibration
    emc = None
    if ct.encoder_minus_commanded_urad is not None:
        e = ct.encoder_minus_commanded_urad
        emc = (e.ns / 1e6, e.ew / 1e6)
    identity = dict(ct.rig_identity) if ct.rig_identity is not None else None
    provenance = dict(data["calibration"])  # the fit's free-form record
    sha_file = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    return CalibrationFile(str(path), mirror, ct.nominal_mode, sha_file, provenance, emc,
                           identity, ct.rig_sha256)


def _calibration_from(scene_path: str, rel: str) -> CalibrationFile:
    """``[mirror] calibration = "cal.toml"`` (relative to the scene file): the gimbal that
    `bench calibrate` fitted."""
    where = f"{scene_path}:mirror.calibration"
    path = Path(rel) if Path(rel).is_absolute() else Path(scene_path).parent / rel
    if not path.is_file():
        raise InputError(f"no such file {str(path)!r}", where)
    try:
        return load_calibration(path)
    except InputError as exc:
        raise InputError(str(exc), where) from None


def _region(r) -> tuple[Region, float | None]:
    sub_lon = None if r.sub_lon_deg is None else r.sub_lon_deg * _DEG
    d = lambda x: x * _DEG  # noqa: E731
    if r.kind in ("box", "grid"):
        grid = r.kind == "grid"
        return Region(r.kind, ew_min=d(r.ew_min_deg), ew_max=d(r.ew_max_deg),
                      ns_min=d(r.ns_min_deg), ns_max=d(r.ns_max_deg),
                      n_ew=r.points_ew if grid else None, n_ns=r.points_ns if grid else None), sub_lon
    if r.kind == "sector":
        lon_max = r.lon_max_deg
        if lon_max < r.lon_min_deg:  # the sector crosses the antimeridian (e.g. 170 .. -170)
            lon_max += 360.0
        return Region(r.kind, lat_min=d(r.lat_min_deg), lat_max=d(r.lat_max_deg),
                      lon_min=d(r.lon_min_deg), lon_max=d(lon_max)), sub_lon
    if r.kind == "point":
        return Region(r.kind, ew=d(r.ew_deg), ns=d(r.ns_deg)), sub_lon
    return Region(r.kind), sub_lon


def load_scene(path) -> Scene:
    """Load and validate a scene TOML file (degrees in the file, radians in the result)."""
    return _scene_from(*_read_toml(path))


def scene_from_text(text: str, path) -> Scene:
    """A scene from its TOML ``text`` as if it were the file ``path`` (errors name it, and a
    relative ``[mirror] calibration`` is found beside it): a run log's stored scene."""
    return _scene_from(str(path), _parse_toml(text, str(path)))


def _scene_from(name: str, data: dict) -> Scene:
    m = validate(SceneModel, data, name)
    scene_name = m.name if m.name is not None else Path(name).stem
    cal = None
    if isinstance(m.mirror, scene_schema.CalibratedMirror):
        cal = _calibration_from(name, m.mirror.calibration)
        mirror, mode = cal.mirror, "general"
    else:
        mirror, mode = _mirror(m.mirror, f"{name}:mirror")
    region, sub_lon = _region(m.region)
    sc, se = m.scan, m.settle
    if se.kind == "dwell":
        settle = Settle("dwell", dwell_s=se.dwell_s)
    else:
        settle = Settle("encoder", dwell_s=se.dwell_s, counts=se.counts, timeout_s=se.timeout_s)
    stem = m.output.stem if m.output.stem is not None else scene_name
    if not _STEM.match(stem) or ".." in stem:
        raise InputError(f"must be a plain file stem (letters, digits, '_', '-', '.'; no "
                         f"folders), got '{stem}'",
                         f"{name}:output.stem" if m.output.stem is not None else f"{name}:output")
    crit = m.criteria
    scene = Scene(path=name, name=scene_name, mirror=mirror, mirror_mode=mode, region=region,
                  sub_lon=sub_lon, frame_ew=m.frame.ew_deg * _DEG, frame_ns=m.frame.ns_deg * _DEG,
                  overlap=m.frame.overlap, pattern=sc.pattern, settle=settle, repeats=sc.repeats,
                  space_looks=tuple((a * _DEG, b * _DEG) for a, b in sc.space_looks_deg),
                  lost_steps=LostSteps(m.lost_steps.threshold_counts, m.lost_steps.action),
                  criteria=Criteria(crit.max_urad, crit.rms_urad, crit.p9973_urad,
                                    crit.max_rotation_urad, crit.max_frame_time_s,
                                    crit.max_cross_scan_urad, crit.max_along_scan_urad,
                                    crit.max_smear_urad),
                  output_stem=stem, description=m.description, calibration=cal,
                  approach=sc.approach, approach_overshoot=sc.approach_overshoot_deg * _DEG,
                  rate=None if sc.rate_deg_s is None else sc.rate_deg_s * _DEG,
                  sample_hz=sc.sample_hz if sc.sample_hz is not None else scene_schema.SAMPLE_HZ_DEFAULT,
                  integration_s=m.frame.integration_s)
    _check_grid_size(scene)
    return scene


def _check_grid_size(scene: Scene) -> None:
    """Refuse absurd plans before any planning: count every dimension (the region's frames,
    estimated from its bounding box in optical angles, sectors bounded by the Earth disk; the
    space looks; the repeats) before anything is allocated."""
    reg = scene.region
    if reg.kind in ("point", "grid"):
        if reg.kind == "point":
            n = 1
        else:
            assert reg.n_ew is not None and reg.n_ns is not None  # a grid region has both
            n = reg.n_ew * reg.n_ns
    else:
        if reg.kind == "box":
            assert None not in (reg.ew_min, reg.ew_max, reg.ns_min, reg.ns_max)  # a box has all
            w, h = reg.ew_max - reg.ew_min, reg.ns_max - reg.ns_min  # type: ignore[operator]  # asserted just above (mypy narrows no tuple membership)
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

DEFAULT_RIG_NAME = "<default simulated rig>"  # the path of the rig load_rig(None) gives
# The default simulated rig: one file, shipped with the package (rigs/sim.toml is a link to it),
# read once here so that `bench` works from any directory.
DEFAULT_RIG_FILE = Path(__file__).with_name("default_rig.toml")
DEFAULT_RIG: dict = files.load_toml(DEFAULT_RIG_FILE)

def step_cycle_counts(axis: AxisConfig, encoder: EncoderConfig) -> float:
    """Encoder counts one lost stepper cycle (4 full steps, 1/STEP_CYCLES_PER_REV of a motor
    revolution) moves the mirror by: the least slip the lost-step check can be asked to see."""
    return rig_schema.step_cycle_counts(axis.gear_ratio, encoder.counts_per_rad)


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
    m = validate(RigModel, data, name)
    raw = lambda *keys: dict(_get(data, keys) or {})  # noqa: E731 - params as the file gave them
    axes = {}
    for role in ROLES:
        a = getattr(m.axes, role)
        lo, hi = a.soft_limits_deg
        axes[role] = AxisConfig(a.driver, raw("axes", role, "params"), a.steps_per_rev,
                                a.gear_ratio, (lo * _DEG, hi * _DEG), a.home_deg * _DEG,
                                a.max_speed_steps_s, a.accel_steps_s2, a.resonance_hz,
                                a.damping_ratio, a.home_speed_steps_s, a.home_approach_steps)
    encoders = {}
    for role in ROLES:
        e = getattr(m.encoders, role)
        encoders[role] = EncoderConfig(e.driver, raw("encoders", role, "params"), e.per_rad,
                                       e.zero_counts, e.noise_counts)
    truth = None if m.truth is None else TruthConfig(m.truth.driver, raw("truth", "params"))
    clock = m.clock or ("sim" if m.simulated else "real")
    # a simulated clock does not move while a driver talks to an emulator: no per-frame
    # overhead there; a real bus costs time (a guess of 5 ms a frame unless the rig says)
    overhead = m.frame_overhead_s if m.frame_overhead_s is not None else \
        (0.0 if clock == "sim" else 0.005)
    mounting_deg = tuple(m.mounting_deg) if m.mounting_deg is not None else (0.0, 0.0, 0.0)
    return RigConfig(path=name, name=m.name if m.name is not None else Path(name).stem,
                     simulated=m.simulated, seed=m.seed, clock=clock, axes=axes,
                     encoders=encoders, truth=truth, faults=m.faults.by_role(),
                     bus=m.bus or "tcp", sim_mirror=m.sim_mirror, frame_overhead_s=overhead,
                     settle_estimate_s=m.settle_estimate_s, mounting_deg=mounting_deg,
                     mounting=mounting_matrix(*(math.radians(a) for a in mounting_deg)))


def _get(data, keys):
    for k in keys:
        if not isinstance(data, dict):
            return None
        data = data.get(k)
    return data
