"""Modbus register maps as data: load and validate a device profile (TOML).

A profile describes one device model: where its values live (addresses, 16/32-bit
types, word order, scaling), how its commands are written (register blocks or coils,
with the retry class of each step), which status bits mean what, and what the device
allows per read (register count, alignment). The file is checked against its declared model
(:class:`drivers.modbus.profile_schema.ProfileModel`, strict); an error names the file and
the dotted key (``ConfigurationError(device=<file>, where=<key>)``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from drivers import files
from drivers.errors import ConfigurationError
from drivers.modbus.profile_schema import (DRIVE_COMMANDS, DRIVE_REGISTERS,  # noqa: F401
                                           ENCODER_COMMANDS, ENCODER_REGISTERS, KINDS, RETRY,
                                           STATUS_BITS, TABLES, TYPES, ProfileModel)
from drivers.schema import ValidationError, describe

PROFILE_DIR = Path(__file__).resolve().parent.parent / "profiles"

_WORDS = {k: v[0] for k, v in TYPES.items()}
_SIGNED = {k: v[1] for k, v in TYPES.items()}


@dataclass(frozen=True)
class Register:
    """One value in the map: ``address`` of its first 16-bit word, its type and scale."""

    name: str
    address: int
    type: str = "uint16"
    table: str = "holding"
    scale: float = 1.0

    @property
    def words(self) -> int:
        """16-bit registers the value occupies (1 or 2)."""
        return _WORDS[self.type]

    @property
    def signed(self) -> bool:
        """True for two's-complement types."""
        return _SIGNED[self.type]


@dataclass(frozen=True)
class Step:
    """One wire write of a command: a register block (FC16) or a coil (FC5).

    ``words`` items are ints or the tokens ``"target"`` (the 32-bit target, split by the
    profile's word order) and ``"motion.<key>"``. ``retry`` says whether re-sending it
    after an unanswered attempt is safe (``safe``), safe after a status read-back shows
    it did not take effect (``verify``), or never automatic (``never``).
    """

    write: int | None = None
    words: tuple = ()
    coil: int | None = None
    value: bool = True
    retry: str = "safe"


@dataclass(frozen=True)
class Mapping:
    """A drive's address-mapping feature: registers polled in one read of a mapped block."""

    config_address: int
    read_address: int
    slots: int


@dataclass(frozen=True)
class Profile:
    """A validated device profile (see the module docstring and drivers/profiles/*.toml)."""

    path: str
    name: str
    kind: str
    model: str
    manual: str
    word_order: str
    max_read_registers: int
    read_alignment: int
    max_read_gap: int
    channels: int
    channel_stride: int
    coil_stride: int
    registers: dict
    status_bits: dict = field(default_factory=dict)
    alarms: dict = field(default_factory=dict)
    motion: dict = field(default_factory=dict)
    commands: dict = field(default_factory=dict)
    mapping: Mapping | None = None
    speed: "Speed | None" = None
    no_speed: str | None = None

    def register(self, name: str, channel: int = 0) -> Register:
        """The register ``name`` of ``channel`` (addresses offset by the channel stride)."""
        r = self.registers[name]
        if channel == 0:
            return r
        return Register(r.name, r.address + channel * self.channel_stride, r.type, r.table, r.scale)


@dataclass(frozen=True)
class Speed:
    """A drive's speed command (``[speed]`` of its profile): ``unit`` "rpm" (of a motor with
    ``pulses_per_rev`` steps a revolution) or "steps/s", whole units; at most ``max``;
    ``default`` the speed of a move without one (None: the drive's own); ``register`` a
    32-bit register written before a move whose speed changed (None: move_to's "speed"
    word)."""

    unit: str
    pulses_per_rev: int | None
    max: int
    default: int | None
    register: int | None
    source: str

    @property
    def steps_s_per_unit(self) -> float:
        """Steps/s of one unit."""
        if self.unit == "rpm":
            assert self.pulses_per_rev is not None
            return self.pulses_per_rev / 60.0
        return 1.0

    def units(self, steps_s: float) -> int:
        """The whole speed units the drive is sent for ``steps_s`` (rounded to nearest)."""
        return round(steps_s / self.steps_s_per_unit)

    def steps_s(self, units: int) -> float:
        """Steps/s of ``units`` speed units."""
        return units * self.steps_s_per_unit


def resolve(profile: str) -> Path:
    """Path of a shipped profile name (``leadshine_cs2rs``) or of a profile file path."""
    p = Path(profile)
    if p.suffix == ".toml" or p.parent != Path("."):
        return p
    return PROFILE_DIR / f"{profile}.toml"


def shipped() -> list[str]:
    """Names of the profiles shipped in drivers/profiles."""
    return sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))


def load_profile(profile: str | Path) -> Profile:
    """Load and validate a profile by shipped name or path (ConfigurationError on any bad key)."""
    path = resolve(str(profile))
    src = str(path)
    if not path.exists():
        raise ConfigurationError(src, f"no such profile; shipped: {', '.join(shipped())}", "profile")
    try:
        data = files.load_toml(path)
    except files.FileProblem as exc:
        where = f" (line {exc.line})" if exc.line else ""
        raise ConfigurationError(src, f"{exc}{where}", "profile") from None
    return _build(src, data)


def _build(src: str, data: dict) -> Profile:
    try:
        m = ProfileModel.model_validate(data)
    except ValidationError as exc:
        key, message = describe(exc, ProfileModel)
        raise ConfigurationError(src, message, key or None) from None
    d = m.device
    registers = {name: Register(name, r.address, r.type, r.table, float(r.scale))
                 for name in ("position", "status", "alarm", "target")
                 if (r := getattr(m.registers, name)) is not None}
    status_bits = {} if m.status_bits is None else \
        {k: v for k, v in m.status_bits.model_dump().items() if v is not None}
    commands = {}
    for name, steps in m.commands:
        if steps is not None:
            commands[name] = tuple(
                Step(coil=s.coil, value=True if s.value is None else s.value, retry=s.retry)
                if s.coil is not None else Step(write=s.write, words=tuple(s.words), retry=s.retry)
                for s in steps)
    mapping = None if m.mapping is None else Mapping(m.mapping.config_address,
                                                     m.mapping.read_address, m.mapping.slots)
    sp = m.speed
    speed = None if sp is None else Speed(sp.unit, sp.pulses_per_rev, sp.max, sp.default,
                                          sp.write, sp.source)
    return Profile(src, d.name, d.kind, d.model, d.manual, d.word_order, d.max_read_registers,
                   d.read_alignment, d.max_read_gap, d.channels, d.channel_stride, d.coil_stride,
                   registers, status_bits, {int(c, 0): t for c, t in m.alarms.items()},
                   dict(m.motion), commands, mapping, speed, m.no_speed)


# -- a rig's Modbus params against their profile (bench.scene.rig_schema, at load) ----------
_PROFILE_KIND = {"modbus-drive": "drive", "modbus-encoder": "encoder"}

_profiles: dict = {}  # (path, mtime, size) -> Profile: a rig names one profile several times


def cached_profile(name: str) -> Profile:
    """:func:`load_profile`, once per file version (its path, mtime and size): what a rig's
    check and the bus cost model read many times over. Its errors are load_profile's, and a
    profile that fails to load is not remembered."""
    path = resolve(name)
    try:
        st = path.stat()
        key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    except OSError:
        return load_profile(name)  # its own error: no such profile
    if key not in _profiles:
        _profiles[key] = load_profile(name)
    return _profiles[key]


def check_modbus_profile(driver: str, params) -> None:
    """The profile a Modbus device names loads, is of the driver's kind and has its channel;
    else :class:`drivers.errors.ConfigurationError` with ``where`` the params key to blame
    (``profile`` or ``channel``) and the profile file's own error in the message."""
    try:
        prof = cached_profile(params.profile)
    except ConfigurationError as exc:
        raise ConfigurationError(driver, str(exc), "profile") from None
    want = _PROFILE_KIND[driver]
    if prof.kind != want:
        raise ConfigurationError(driver, f"{prof.path} is a {prof.kind} profile; driver "
                                 f"{driver} needs {'an' if want == 'encoder' else 'a'} {want} "
                                 f"profile", "profile")
    if params.channel >= prof.channels:
        raise ConfigurationError(driver, f"channel {params.channel} not in 0.."
                                 f"{prof.channels - 1} of profile {prof.name}", "channel")
