"""A Modbus device profile (drivers/profiles/*.toml) as a declared model (pydantic v2,
strict; drivers.schema). :func:`drivers.modbus.profile.load_profile` validates a file against
:class:`ProfileModel` and builds the frozen ``Profile`` the drivers use.

Which registers, status bits and commands a profile must (or may) have depends on its
``device.kind``; those checks, and the ones between keys (a register wider than one read,
alignment, ``motion.<key>`` tokens, the size of one FC16 frame), are the model's validator.
"""
from __future__ import annotations

from typing import Annotated, Literal, Union

from annotated_types import Len
from pydantic import BeforeValidator, Field, PlainValidator, model_validator

from drivers.schema import Bounds, Expect, Strict, fail, show

TYPES = {"int16": (1, True), "uint16": (1, False), "int32": (2, True), "uint32": (2, False)}
TABLES = ("holding", "input")
RETRY = ("safe", "verify", "never")
KINDS = ("drive", "encoder")
DRIVE_REGISTERS = {"position": True, "status": True, "alarm": False, "target": False}
ENCODER_REGISTERS = {"position": True, "status": False}
STATUS_BITS = {"enabled": True, "moving": True, "fault": True, "homed": False, "in_position": False}
DRIVE_COMMANDS = {"enable": True, "disable": True, "move_to": True, "home": True, "stop": True,
                  "clear_fault": False}
ENCODER_COMMANDS = {"set_zero": False}

Address = Annotated[int, Bounds(0, 0xFFFF)]


class Device(Strict):
    """What the device is, and what it allows per read."""

    name: str
    kind: Literal["drive", "encoder"]
    model: str
    manual: str = Field(description="the manual (and sections) the map was written from")
    word_order: Literal["big", "little"] = Field("big", description="32-bit values: which "
                                                 "16-bit word comes first")
    max_read_registers: Annotated[int, Bounds(1, 125)] = 125
    read_alignment: Annotated[int, Bounds(1, 2)] = 1
    max_read_gap: Annotated[int, Bounds(0, 125)] = 0
    channels: Annotated[int, Bounds(1, 16)] = 1
    channel_stride: Annotated[int, Bounds(0, 4096)] = 0
    coil_stride: Annotated[int, Bounds(0, 4096)] = 0

    @model_validator(mode="after")
    def _stride(self):
        if self.channels > 1 and self.channel_stride == 0:
            raise fail("channel_stride", "must be > 0 when device.channels > 1")
        return self


class RegisterSpec(Strict):
    """One value in the map: the address of its first 16-bit word, its type and scale."""

    address: Address
    type: Literal["int16", "uint16", "int32", "uint32"] = "uint16"
    table: Literal["holding", "input"] = "holding"
    scale: Annotated[float, Bounds()] = 1.0

    @model_validator(mode="after")
    def _scale(self):
        if self.scale == 0:
            raise fail("scale", f"must be a finite non-zero number, got {show(self.scale)}")
        return self


class Registers(Strict):
    """Drives: position and status, optionally alarm and target; encoders: position, status."""

    position: RegisterSpec | None = None
    status: RegisterSpec | None = None
    alarm: RegisterSpec | None = None
    target: RegisterSpec | None = None


Bit = Annotated[int, Bounds(0, 31)]


class StatusBits(Strict):
    """Bit numbers in the status register (drives)."""

    enabled: Bit | None = None
    moving: Bit | None = None
    fault: Bit | None = None
    homed: Bit | None = None
    in_position: Bit | None = None


def _word(v):
    if isinstance(v, str):
        if v in ("target", "speed") or v.startswith("motion."):
            return v
        raise fail(None, f"unknown token {v!r}; expected \"target\", \"speed\" or \"motion.<key>\"")
    if isinstance(v, bool) or not isinstance(v, int):
        raise fail(None, f"must be an integer or a token, got {show(v)}")
    if not 0 <= v <= 0xFFFF:
        raise fail(None, f"must be in [0, 65535], got {v}")
    return v


Word = Annotated[Union[int, str], PlainValidator(_word, json_schema_input_type=Union[  # noqa: UP007
    Annotated[int, Field(ge=0, le=0xFFFF)], Literal["target", "speed"],
    Annotated[str, Field(pattern=r"^motion\.")]])]


class Step(Strict):
    """One wire write of a command: a register block (FC16) or a coil (FC5)."""

    write: Address | None = Field(None, description="first register of the block")
    words: Annotated[list[Word], Expect("a non-empty array")] | None = Field(
        None, description='ints, "target" (the 32-bit target), "speed" (the move\'s speed '
        'word, [speed]) or "motion.<key>"')
    coil: Address | None = None
    value: bool | None = None
    retry: Literal["safe", "verify", "never"] = "safe"

    @model_validator(mode="after")
    def _shape(self):
        if (self.write is None) == (self.coil is None):
            raise fail(None, "needs exactly one of 'write' (register block) or 'coil'")
        if self.coil is not None and self.words is not None:
            raise fail("words", "a coil step has 'value', not 'words'")
        if self.write is not None:
            if self.value is not None:
                raise fail("value", "a register step has 'words', not 'value'")
            if not self.words:
                raise fail("words", "must be a non-empty array")
        return self


Steps = Annotated[list[Step], Len(1), Expect("a table or a non-empty array of tables"),
                  BeforeValidator(lambda v: [v] if isinstance(v, dict) else v,
                                  json_schema_input_type=Union[Step, list[Step]])]  # noqa: UP007


class Commands(Strict):
    """Drives: enable, disable, move_to, home, stop (clear_fault optional); encoders: set_zero."""

    enable: Steps | None = None
    disable: Steps | None = None
    move_to: Steps | None = None
    home: Steps | None = None
    stop: Steps | None = None
    clear_fault: Steps | None = None
    set_zero: Steps | None = None


class MappingSpec(Strict):
    """A drive's address mapping: registers polled in one read of a mapped block."""

    config_address: Address
    read_address: Address
    slots: Annotated[int, Bounds(1, 125)]


class SpeedSpec(Strict):
    """How a drive takes a move's speed: its unit and resolution, its bounds, and where it
    goes (the ``"speed"`` word of move_to's frame, or a register written before the move when
    the speed changes)."""

    unit: Literal["rpm", "steps/s"] = Field(description="whole units: the resolution")
    pulses_per_rev: Annotated[int, Bounds(1, 1 << 24)] | None = Field(
        None, description="steps (pulses) per motor revolution, as set on the drive (rpm only)")
    max: Annotated[int, Bounds(1, 1 << 31)] = Field(description="the highest speed the driver "
                                                    "asks, in unit")
    default: Annotated[int, Bounds(1, 1 << 31)] | None = Field(
        None, description="the speed of a move without one, in unit (else the drive's own)")
    write: Address | None = Field(None, description="32-bit register written with the speed "
                                     "before a move whose speed differs from the last one")
    source: str = Field(description="the manual section (or other source) of the above")

    @model_validator(mode="after")
    def _rpm(self):
        if self.unit == "rpm" and self.pulses_per_rev is None:
            raise fail("pulses_per_rev", "required when unit is \"rpm\"")
        if self.default is not None and self.default > self.max:
            raise fail("default", f"{self.default} is above max {self.max}")
        return self


class ProfileModel(Strict):
    """A Modbus device profile: the register map of one device model, as data."""

    device: Device
    registers: Registers = Field(default_factory=Registers)
    status_bits: StatusBits | None = None
    alarms: dict[str, str] = Field(default_factory=dict, description='alarm code ("0x0006") '
                                                                     '-> text')
    motion: dict[str, Address] = Field(default_factory=dict, description="values the "
                                       "commands' words name as motion.<key>")
    commands: Commands = Field(default_factory=Commands)
    mapping: MappingSpec | None = None
    speed: SpeedSpec | None = Field(None, description="moves at a set speed (drives; none: "
                                    "the drive has no speed command)")
    no_speed: str | None = Field(None, description="why the drive has no speed command, where "
                                 "it has none")

    @model_validator(mode="after")
    def _by_kind(self):
        drive = self.device.kind == "drive"
        regs_spec = DRIVE_REGISTERS if drive else ENCODER_REGISTERS
        max_regs, align = self.device.max_read_registers, self.device.read_alignment
        for name in Registers.model_fields:
            r = getattr(self.registers, name)
            if name not in regs_spec:
                if r is not None:
                    raise fail(f"registers.{name}", f"unknown key for a {self.device.kind}; "
                               f"expected one of {', '.join(sorted(regs_spec))}")
                continue
            if r is None:
                if regs_spec[name]:
                    raise fail(f"registers.{name}", "required key is missing")
                continue
            if TYPES[r.type][0] > max_regs:
                raise fail(f"registers.{name}.type", f"needs {TYPES[r.type][0]} registers but "
                           f"device.max_read_registers is {max_regs}")
            if align == 2 and r.address % 2:
                raise fail(f"registers.{name}.address", "must be even: device.read_alignment is 2")
        if drive:
            if self.status_bits is None:
                raise fail("status_bits", "required key is missing")
            width = TYPES[self.registers.status.type][0] * 16
            for name, required in STATUS_BITS.items():
                bit = getattr(self.status_bits, name)
                if bit is None and required:
                    raise fail(f"status_bits.{name}", "required key is missing")
                if bit is not None and bit >= width:
                    raise fail(f"status_bits.{name}", f"must be in [0, {width - 1}], got {bit}")
        elif self.status_bits is not None:
            raise fail("status_bits", "only drives have status bits")
        for code in self.alarms:
            try:
                int(code, 0)
            except ValueError:
                raise fail(f"alarms.{code}", 'key must be an integer code such as "0x0001"') from None
        cmd_spec = DRIVE_COMMANDS if drive else ENCODER_COMMANDS
        for name in Commands.model_fields:
            steps = getattr(self.commands, name)
            if name not in cmd_spec:
                if steps is not None:
                    raise fail(f"commands.{name}", f"unknown key for a {self.device.kind}; "
                               f"expected one of {', '.join(sorted(cmd_spec))}")
                continue
            if steps is None:
                if cmd_spec[name]:
                    raise fail(f"commands.{name}", f"required key is missing (a {self.device.kind} "
                                                   f"profile needs this command)")
                continue
            for i, s in enumerate(steps):
                self._check_words(f"commands.{name}[{i}]", s, max_regs)
        if self.mapping is not None and not drive:
            raise fail("mapping", "only drives use an address mapping here")
        if self.speed is not None:
            if not drive:
                raise fail("speed", "only drives have a speed")
            if self.no_speed is not None:
                raise fail("no_speed", "a profile with [speed] has a speed command")
            if self.speed.max > 0xFFFF and self.speed.write is None:
                raise fail("speed.max", "a \"speed\" word is 16 bits: max must be <= 65535")
            if self.speed.write is not None and self.speed.write % 2 and align == 2:
                raise fail("speed.write", "must be even: device.read_alignment is 2")
        words = [w for steps in (self.commands.move_to or []) for w in (steps.words or [])]
        if "speed" in words and (self.speed is None or self.speed.write is not None):
            raise fail("commands.move_to", "a \"speed\" word needs a [speed] table without "
                       "'write'")
        if "speed" in words and self.speed is not None and self.speed.default is None:
            raise fail("speed.default", "required: move_to's \"speed\" word needs the speed of "
                       "a move without one")
        if self.speed is not None and self.speed.write is None and "speed" not in words:
            raise fail("speed", "needs 'write' or a \"speed\" word in commands.move_to")
        return self

    def _check_words(self, key: str, s: Step, max_regs: int) -> None:
        if s.words is None:
            return
        n = 0
        for i, w in enumerate(s.words):
            if w == "target":
                n += 2
            elif w == "speed":
                n += 1
            elif isinstance(w, str):
                if w[7:] not in self.motion:
                    raise fail(f"{key}.words[{i}]", f"refers to {w!r} but [motion] has no key "
                                                    f"{w[7:]!r}")
                n += 1
            else:
                n += 1
        if n > min(max_regs, 123):
            raise fail(f"{key}.words", f"writes {n} registers, more than one FC16 frame allows")
