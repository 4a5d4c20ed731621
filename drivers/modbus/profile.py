"""Modbus register maps as data: load and validate a device profile (TOML).

A profile describes one device model: where its values live (addresses, 16/32-bit
types, word order, scaling), how its commands are written (register blocks or coils,
with the retry class of each step), which status bits mean what, and what the device
allows per read (register count, alignment). Every key is checked; an error names the
file and the key (``ConfigurationError(device=<file>, where=<key>)``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from drivers import files
from drivers.errors import ConfigurationError

PROFILE_DIR = Path(__file__).resolve().parent.parent / "profiles"

TYPES = {"int16": (1, True), "uint16": (1, False), "int32": (2, True), "uint32": (2, False)}
_WORDS = {k: v[0] for k, v in TYPES.items()}
_SIGNED = {k: v[1] for k, v in TYPES.items()}
TABLES = ("holding", "input")
RETRY = ("safe", "verify", "never")
KINDS = ("drive", "encoder")
DRIVE_REGISTERS = {"position": True, "status": True, "alarm": False, "target": False}
ENCODER_REGISTERS = {"position": True, "status": False}
STATUS_BITS = {"enabled": True, "moving": True, "fault": True, "homed": False, "in_position": False}
DRIVE_COMMANDS = {"enable": True, "disable": True, "move_to": True, "home": True, "stop": True,
                  "clear_fault": False}
ENCODER_COMMANDS = {"set_zero": False}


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

    def register(self, name: str, channel: int = 0) -> Register:
        """The register ``name`` of ``channel`` (addresses offset by the channel stride)."""
        r = self.registers[name]
        if channel == 0:
            return r
        return Register(r.name, r.address + channel * self.channel_stride, r.type, r.table, r.scale)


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
    return _parse(src, data)


def _fail(src, key, msg):
    raise ConfigurationError(src, msg, key)


def _only(src, prefix, table, allowed):
    if not isinstance(table, dict):
        _fail(src, prefix, "must be a table")
    for k in table:
        if k not in allowed:
            _fail(src, f"{prefix}.{k}" if prefix else k,
                  f"unknown key; expected one of {', '.join(sorted(allowed))}")


def _int(src, key, v, lo, hi):
    if isinstance(v, bool) or not isinstance(v, int):
        _fail(src, key, f"must be an integer, got {v!r}")
    if not lo <= v <= hi:
        _fail(src, key, f"must be in [{lo}, {hi}], got {v}")
    return v


def _str(src, key, v, choices=None):
    if not isinstance(v, str):
        _fail(src, key, f"must be a string, got {v!r}")
    if choices is not None and v not in choices:
        _fail(src, key, f"must be one of {', '.join(choices)}, got {v!r}")
    return v


def _parse(src: str, data: dict) -> Profile:
    _only(src, "", data, {"device", "registers", "status_bits", "alarms", "motion", "commands",
                          "mapping"})
    if "device" not in data:
        _fail(src, "device", "missing table")
    dev = data["device"]
    _only(src, "device", dev, {"name", "kind", "model", "manual", "word_order",
                               "max_read_registers", "read_alignment", "max_read_gap",
                               "channels", "channel_stride", "coil_stride"})
    for req in ("name", "kind", "model", "manual"):
        if req not in dev:
            _fail(src, f"device.{req}", "missing key")
    kind = _str(src, "device.kind", dev["kind"], KINDS)
    word_order = _str(src, "device.word_order", dev.get("word_order", "big"), ("big", "little"))
    max_regs = _int(src, "device.max_read_registers", dev.get("max_read_registers", 125), 1, 125)
    align = _int(src, "device.read_alignment", dev.get("read_alignment", 1), 1, 2)
    gap = _int(src, "device.max_read_gap", dev.get("max_read_gap", 0), 0, 125)
    channels = _int(src, "device.channels", dev.get("channels", 1), 1, 16)
    stride = _int(src, "device.channel_stride", dev.get("channel_stride", 0), 0, 4096)
    cstride = _int(src, "device.coil_stride", dev.get("coil_stride", 0), 0, 4096)
    if channels > 1 and stride == 0:
        _fail(src, "device.channel_stride", "must be > 0 when device.channels > 1")

    regs_spec = DRIVE_REGISTERS if kind == "drive" else ENCODER_REGISTERS
    regs_raw = data.get("registers", {})
    _only(src, "registers", regs_raw, set(regs_spec))
    registers = {}
    for name, required in regs_spec.items():
        if name not in regs_raw:
            if required:
                _fail(src, f"registers.{name}", "missing table")
            continue
        key = f"registers.{name}"
        r = regs_raw[name]
        _only(src, key, r, {"address", "type", "table", "scale"})
        if "address" not in r:
            _fail(src, f"{key}.address", "missing key")
        scale = r.get("scale", 1.0)
        if (isinstance(scale, bool) or not isinstance(scale, (int, float)) or scale == 0
                or not math.isfinite(scale)):   # TOML has nan and inf
            _fail(src, f"{key}.scale", f"must be a finite non-zero number, got {scale!r}")
        reg = Register(name, _int(src, f"{key}.address", r["address"], 0, 0xFFFF),
                       _str(src, f"{key}.type", r.get("type", "uint16"), tuple(TYPES)),
                       _str(src, f"{key}.table", r.get("table", "holding"), TABLES), float(scale))
        if reg.words > max_regs:
            _fail(src, f"{key}.type", f"needs {reg.words} registers but device.max_read_registers "
                                      f"is {max_regs}")
        if align == 2 and reg.address % 2:
            _fail(src, f"{key}.address", "must be even: device.read_alignment is 2")
        registers[name] = reg

    status_bits = {}
    if kind == "drive":
        sb = data.get("status_bits")
        if sb is None:
            _fail(src, "status_bits", "missing table")
        _only(src, "status_bits", sb, set(STATUS_BITS))
        width = registers["status"].words * 16
        for name, required in STATUS_BITS.items():
            if name in sb:
                status_bits[name] = _int(src, f"status_bits.{name}", sb[name], 0, width - 1)
            elif required:
                _fail(src, f"status_bits.{name}", "missing key")
    elif "status_bits" in data:
        _fail(src, "status_bits", "only drives have status bits")

    alarms = {}
    for code, text in data.get("alarms", {}).items():
        try:
            c = int(code, 0)
        except ValueError:
            _fail(src, f"alarms.{code}", "key must be an integer code such as \"0x0001\"")
        alarms[c] = _str(src, f"alarms.{code}", text)

    motion = {}
    for k, v in data.get("motion", {}).items():
        motion[k] = _int(src, f"motion.{k}", v, 0, 0xFFFF)

    cmd_spec = DRIVE_COMMANDS if kind == "drive" else ENCODER_COMMANDS
    cmds_raw = data.get("commands", {})
    _only(src, "commands", cmds_raw, set(cmd_spec))
    commands = {}
    for name, required in cmd_spec.items():
        if name not in cmds_raw:
            if required:
                _fail(src, f"commands.{name}", "missing command")
            continue
        steps_raw = cmds_raw[name]
        if isinstance(steps_raw, dict):
            steps_raw = [steps_raw]
        if not isinstance(steps_raw, list) or not steps_raw:
            _fail(src, f"commands.{name}", "must be a table or a non-empty array of tables")
        commands[name] = tuple(_step(src, f"commands.{name}[{i}]", s, motion, max_regs)
                               for i, s in enumerate(steps_raw))

    mapping = None
    if "mapping" in data:
        m = data["mapping"]
        _only(src, "mapping", m, {"config_address", "read_address", "slots"})
        for k in ("config_address", "read_address", "slots"):
            if k not in m:
                _fail(src, f"mapping.{k}", "missing key")
        mapping = Mapping(_int(src, "mapping.config_address", m["config_address"], 0, 0xFFFF),
                          _int(src, "mapping.read_address", m["read_address"], 0, 0xFFFF),
                          _int(src, "mapping.slots", m["slots"], 1, 125))
        if kind != "drive":
            _fail(src, "mapping", "only drives use an address mapping here")

    return Profile(src, _str(src, "device.name", dev["name"]), kind,
                   _str(src, "device.model", dev["model"]), _str(src, "device.manual", dev["manual"]),
                   word_order, max_regs, align, gap, channels, stride, cstride, registers,
                   status_bits, alarms, motion, commands, mapping)


def _step(src, key, s, motion, max_regs) -> Step:
    if not isinstance(s, dict):
        _fail(src, key, "must be a table")
    _only(src, key, s, {"write", "words", "coil", "value", "retry"})
    retry = _str(src, f"{key}.retry", s.get("retry", "safe"), RETRY)
    if ("write" in s) == ("coil" in s):
        _fail(src, key, "needs exactly one of 'write' (register block) or 'coil'")
    if "coil" in s:
        if "words" in s:
            _fail(src, f"{key}.words", "a coil step has 'value', not 'words'")
        value = s.get("value", True)
        if not isinstance(value, bool):
            _fail(src, f"{key}.value", f"must be true or false, got {value!r}")
        return Step(coil=_int(src, f"{key}.coil", s["coil"], 0, 0xFFFF), value=value, retry=retry)
    if "value" in s:
        _fail(src, f"{key}.value", "a register step has 'words', not 'value'")
    words = s.get("words")
    if not isinstance(words, list) or not words:
        _fail(src, f"{key}.words", "must be a non-empty array")
    n = 0
    for i, w in enumerate(words):
        wk = f"{key}.words[{i}]"
        if isinstance(w, str):
            if w == "target":
                n += 2
            elif w.startswith("motion."):
                if w[7:] not in motion:
                    _fail(src, wk, f"refers to {w!r} but [motion] has no key {w[7:]!r}")
                n += 1
            else:
                _fail(src, wk, f"unknown token {w!r}; expected \"target\" or \"motion.<key>\"")
        else:
            _int(src, wk, w, 0, 0xFFFF)
            n += 1
    if n > min(max_regs, 123):
        _fail(src, f"{key}.words", f"writes {n} registers, more than one FC16 frame allows")
    return Step(write=_int(src, f"{key}.write", s["write"], 0, 0xFFFF), words=tuple(words),
                retry=retry)
