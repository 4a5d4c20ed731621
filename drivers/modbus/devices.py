"""Modbus stepper drive and absolute encoder, driven entirely by a device profile.

Retry classes of command steps (the profile's ``retry`` key), and why:
  safe    level writes and absolute set-points (enable, disable, stop, a target register):
          writing them twice leaves the device as writing them once -> re-sent on a timeout.
  verify  the trigger of a move to an absolute target. If the answer is lost we cannot
          know whether the drive executed it; re-triggering moves to the same absolute
          target, so it is safe in outcome, but we first ask the drive: with a target
          readback register (profile ``registers.target``) the move ran iff the drive holds
          the new target; without one, only "stopped at the target" counts (a drive still
          moving may be finishing the previous move), and otherwise the step is re-sent.
  never   homing: a second trigger restarts the search. The status is read before the
          trigger; after an unanswered attempt it is read again, and the home counts as
          accepted only if the axis was at rest before and moves now. Otherwise the error
          is raised and the caller decides.
A device's exception response is never retried: it answered, and said no.

Time stamps: an EncoderReading's (and an AxisStatus's) ``t`` is the rig-clock time the
device read its position register, not when the answer arrived: the answer's arrival less
what follows the device's read on this link (:meth:`ModbusLink.sample_to_answer_s`: on TCP
half the link's ``latency_s``; on RTU the answer frame's wire time and then ``latency_s``).
In a batch each unit's read has its own time.
"""
from __future__ import annotations

from drivers.base import Axis, AxisStatus, Encoder, EncoderReading
from timebase.clock import REAL_CLOCK
from drivers.errors import ConfigurationError, DeviceDisconnected, DeviceError, DeviceTimeout, ProtocolError
from drivers.link import attempt
from drivers.modbus.link import LinkSettings, ModbusLink
from drivers.modbus.plan import compile_plan
from drivers.modbus.profile import Profile, Register, load_profile
from drivers.params import ModbusParams, params_of

_AMBIGUOUS = (DeviceTimeout, ProtocolError)   # a trigger's unknown outcomes (not a lost link)
_tuple_new = tuple.__new__                    # the polls' records, as drivers.base builds them


# -- words <-> values ---------------------------------------------------------------------
def decode(reg: Register, words: list[int], word_order: str) -> int:
    """Integer value of ``reg`` from its raw 16-bit words (word order for 32-bit values)."""
    if reg.words == 1:
        raw = words[0] & 0xFFFF
        bits = 16
    else:
        hi, lo = (words[0], words[1]) if word_order == "big" else (words[1], words[0])
        raw = ((hi & 0xFFFF) << 16) | (lo & 0xFFFF)
        bits = 32
    if reg.signed and raw >= 1 << (bits - 1):
        raw -= 1 << bits
    return raw


def encode32(value: int, word_order: str) -> list[int]:
    """Two 16-bit words of a signed 32-bit ``value`` in the profile's word order."""
    raw = value & 0xFFFFFFFF
    hi, lo = raw >> 16, raw & 0xFFFF
    return [hi, lo] if word_order == "big" else [lo, hi]


# -- the devices ------------------------------------------------------------------------------
class _ModbusDevice:
    kind = ""
    DRIVER = ""

    def __init__(self, link: ModbusLink, unit: int, profile: Profile, *, name: str,
                 clock=REAL_CLOCK, channel: int = 0):
        self._fits(profile, channel, name)
        self.link = link
        self.unit = unit
        self.profile = profile
        self.name = name
        self.clock = clock
        self.channel = channel
        self._closed = False
        self._scale = profile.registers["position"].scale
        # status bit masks (0 for a bit the profile does not have: reads as False)
        self._masks = {k: 1 << profile.status_bits[k] if k in profile.status_bits else 0
                       for k in ("enabled", "moving", "fault", "homed", "in_position")}
        # what a poll needs, looked up once: the status masks it tests, and whether the
        # scale is 1 (then the raw integer is the position: no float round trip)
        self._bits = tuple(self._masks[k] for k in ("moving", "enabled", "fault", "homed"))
        self._unit_scale = self._scale == 1.0

    @classmethod
    def _fits(cls, profile: Profile, channel: int, name: str) -> None:
        """ConfigurationError unless ``profile`` is one of this kind with a ``channel``."""
        if profile.kind != cls.kind:
            raise ConfigurationError(profile.path, f"is a {profile.kind} profile, not a "
                                     f"{cls.kind} profile", "device.kind")
        if not 0 <= channel < profile.channels:
            raise ConfigurationError(name, f"channel {channel} not in 0..{profile.channels - 1} "
                                     f"of profile {profile.name}", "channel")

    @classmethod
    def from_config(cls, cfg: dict, *, name: str, clock=REAL_CLOCK):
        """Build from a rig table: port, unit, profile, baudrate, parity, stopbits, timeout,
        retries, channel, latency_s, trace (see README, Modbus section), checked by the
        model :class:`drivers.params.ModbusParams`."""
        p = params_of(cls.DRIVER, cfg, name, ModbusParams)     # types, bounds, defaults: drivers.params
        if p.port is None:
            raise ConfigurationError(name, "missing key 'port'", "port")
        settings = LinkSettings(port=p.port, baudrate=p.baudrate, parity=p.parity,
                                stopbits=p.stopbits, timeout=p.timeout, retries=p.retries,
                                latency_s=p.latency_s)
        profile = load_profile(p.profile)
        unit, channel = p.unit, p.channel
        cls._fits(profile, channel, name)       # every key checked before the port is opened
        link = ModbusLink.shared(settings, device=name, clock=clock)
        try:
            link.start_trace(p.trace, name)
            return cls(link, unit, profile, name=name, clock=clock, channel=channel)
        except BaseException:
            link.release()
            raise

    def _release(self) -> None:
        if not self._closed:
            self._closed = True
            self.link.release()

    def _check_open(self, what: str) -> None:
        if self._closed:
            raise DeviceDisconnected(self.name, "device is closed", what)

    def _sender(self, step, what: str, target: int | None = None):
        """A function ``send(resend)`` writing one profile command step to this device's
        channel (coil or registers offset by the profile's channel strides)."""
        p = self.profile
        if step.coil is not None:
            addr = step.coil + self.channel * p.coil_stride
            return lambda resend: self.link.write_coil(self.name, self.unit, addr, step.value,
                                                       resend=resend, what=what)
        words = self._words(step.words, target)
        addr = step.write + self.channel * p.channel_stride
        return lambda resend: self.link.write(self.name, self.unit, addr, words,
                                              resend=resend, what=what)

    def _words(self, tokens, target) -> list[int]:
        out: list[int] = []
        for t in tokens:
            if t == "target":
                out += encode32(target, self.profile.word_order)
            elif isinstance(t, str):
                out.append(self.profile.motion[t[7:]])
            else:
                out.append(t)
        return out


class ModbusAxis(_ModbusDevice, Axis):
    """A stepper drive on a Modbus unit, described by a drive profile (registry "modbus-drive").

    A status's ``t`` is when the drive read its position register (module docstring)."""

    kind = "drive"
    DRIVER = "modbus-drive"      # its params model (drivers.params)

    def enable(self) -> None:
        self._command("enable")

    def disable(self) -> None:
        self._command("stop")
        self._command("disable")

    def home(self) -> None:
        self._command("home")

    def move_to(self, steps: int, speed: float | None = None) -> None:
        if speed is not None:
            raise self.unsupported_speed()
        if isinstance(steps, bool) or not isinstance(steps, int):
            raise ConfigurationError(self.name, f"target must be an integer step count, got "
                                     f"{steps!r}", "move_to")
        if not -(1 << 31) <= steps < (1 << 31):
            raise ConfigurationError(self.name, f"target {steps} outside the 32-bit range",
                                     "move_to")
        self._command("move_to", steps)

    def stop(self) -> None:
        self._command("stop")

    def clear_fault(self) -> None:
        """Clear a latched drive alarm (profile command ``clear_fault``)."""
        if "clear_fault" not in self.profile.commands:
            raise ConfigurationError(self.profile.path, "profile has no clear_fault command",
                                     "commands.clear_fault")
        self._command("clear_fault")

    def status(self) -> AxisStatus:
        return read_statuses(self.link, [self])[0]

    @staticmethod
    def batch_read(link: ModbusLink, axes) -> list[AxisStatus]:
        """Statuses of ``axes`` on ``link`` in as few reads as their maps allow (what
        :meth:`ModbusLink.axis_statuses` calls the first time it sees these axes)."""
        return read_statuses(link, axes)

    def close(self) -> None:
        """Stop the motor, then release the link; a failed stop is raised after the release."""
        if self._closed:
            return
        err = None
        try:
            self._command("stop")
        except DeviceError as exc:
            err = exc
        finally:
            self._release()
        if err is not None:
            raise type(err)(err.device, f"stop on close failed, the motor may still be moving: "
                            f"{err.message}", err.where)

    # -- commands -----------------------------------------------------------------------------
    def _command(self, name: str, target: int | None = None) -> None:
        self._check_open(name)
        for i, step in enumerate(self.profile.commands[name]):
            send = self._sender(step, f"{name} step {i + 1}", target)
            if step.retry == "safe":
                send(True)
            else:
                self._send_trigger(name, step.retry, send, target)

    def _send_trigger(self, name, retry, send, target) -> None:
        # "moving" after an unanswered trigger is evidence only if the axis was at rest
        # before it: for "never" steps (homing, rare) the status is read first.
        before = self.status() if retry == "never" else None
        attempt(lambda: send(False), retry, attempts=1 + self.link.settings.retries, owner=self.link,
                what=name, verify=lambda: self._took_effect(name, target, before),
                ambiguous=_AMBIGUOUS)

    def _took_effect(self, name, target, before) -> bool:
        """After an ambiguous trigger: does the drive show that it executed ``name``?"""
        st = self.status()
        if name == "move_to":
            if "target" in self.profile.registers:
                # the drive's own copy of the target: the frame that carries it (and the
                # trigger) was executed iff it holds the new value
                reg = self.profile.register("target", self.channel)
                got = decode(reg, self.link.read(self.name, self.unit, reg.table, reg.address,
                                                 reg.words, "target"), self.profile.word_order)
                return got == target and (st.moving or st.position == target)
            # no target readback: only "stopped at the target" is proof; otherwise re-send,
            # which is safe in outcome (an absolute target), even mid-move
            return not st.moving and st.position == target
        return st.moving and before is not None and not before.moving

class ModbusEncoder(_ModbusDevice, Encoder):
    """An absolute encoder (or one channel of an encoder interface) on a Modbus unit
    (registry "modbus-encoder"). A reading's ``t`` is when the device read its position
    register, not when the answer arrived (module docstring)."""

    kind = "encoder"
    DRIVER = "modbus-encoder"

    def read(self) -> EncoderReading:
        return read_positions(self.link, [self])[0]

    @staticmethod
    def batch_read(link: ModbusLink, encoders) -> list[EncoderReading]:
        """Readings of ``encoders`` on ``link`` in as few reads as their maps allow (what
        :meth:`ModbusLink.read_encoders` calls the first time it sees these encoders)."""
        return read_positions(link, encoders)

    def set_zero(self) -> None:
        """Make the current position the encoder's zero (profile command ``set_zero``)."""
        self._check_open("set_zero")
        steps = self.profile.commands.get("set_zero")
        if not steps:
            raise ConfigurationError(self.profile.path, "profile has no set_zero command",
                                     "commands.set_zero")
        # an encoder has no status to verify a trigger by: only "safe" steps are re-sent
        for i, step in enumerate(steps):
            self._sender(step, f"set_zero step {i + 1}")(step.retry == "safe")

    def close(self) -> None:
        self._release()


# -- batched reads ------------------------------------------------------------------------------
def _status_regs(a):
    return {"position": a.profile.register("position", a.channel),
            "status": a.profile.register("status", a.channel)}


def _position_regs(e):
    return {"position": e.profile.register("position", e.channel)}


def _poller(link: ModbusLink, devices, axes: bool):
    """A function polling ``devices`` (all axes, or all encoders): their registers grouped
    per unit into few reads (:func:`drivers.modbus.plan.compile_plan`), decoded into an
    AxisStatus / EncoderReading each. Call it with ``link.lock`` held.

    The plan depends only on the devices (units, channels, profiles), so it is compiled once
    per device set and kept on the link (:meth:`ModbusLink.poll`): a poll then costs what
    pymodbus costs, plus a few compares (each read is the link's :meth:`ModbusLink.read_block`).

    Each result's ``t`` is when its device read the position: the arrival of the answer
    carrying it, less :meth:`ModbusLink.sample_to_answer_s` (one clock reading per read, so
    each unit of a batch has its own time: its request goes out after the previous answer).
    """
    keys = ("position", "status") if axes else ("position",)
    reads = compile_plan(devices, _status_regs if axes else _position_regs, keys,
                         first="status" if axes else None)   # status word, then position
    nk = len(keys)
    # per read: its decoders, the time from the device's sampling to the answer, and the
    # devices whose position it carries (slot = device index * nk + key index; position is key 0)
    steps = tuple((r, tuple((d.slot, d.hi, d.lo, d.top) for d in r.decoders),
                   link.sample_to_answer_s(r.count),
                   tuple(d.slot // nk for d in r.decoders if d.slot % nk == 0)) for r in reads)
    devices = tuple(devices)
    n = nk * len(devices)
    # per device: its position scale (None for 1) and, of axes, its status masks
    # (moving, enabled, fault, homed)
    scales = tuple(None if d._unit_scale else d._scale for d in devices)
    bits = tuple(d._bits for d in devices) if axes else ()
    read_block, ensure_mapping = link.read_block, link.ensure_mapping
    now = devices[0].clock.now          # the rig's clock (every device of a link has it)

    def poll() -> list:
        for d in devices:
            if d._closed:
                d._check_open("read")
        values = [0] * n
        times = [0.0] * len(devices)
        for r, decoders, after_s, owners in steps:
            if r.mapping is not None:
                ensure_mapping(r.device, r.unit, r.config_address, r.mapping)
            words = read_block(r.device, r.unit, r.holding, r.start, r.count, r.where)
            t = now() - after_s
            for i in owners:
                times[i] = t
            for slot, hi, lo, top in decoders:
                raw = words[hi] if lo is None else (words[hi] << 16) | words[lo]
                values[slot] = raw - (top << 1) if top and raw >= top else raw
        if not axes:        # EncoderReading(counts, t), built without its __new__'s frame
            return [_tuple_new(EncoderReading, (v if scale is None else round(v * scale), t))
                    for v, scale, t in zip(values, scales, times)]
        out: list[AxisStatus] = []
        for j, (d, scale, (moving, enabled, fault_bit, homed)) in enumerate(zip(devices, scales, bits)):
            pos, word = values[2 * j], values[2 * j + 1]
            fault = _alarm(link, d) if word & fault_bit else None
            out.append(_tuple_new(AxisStatus, (pos if scale is None else round(pos * scale),   # make_status
                                               bool(word & moving), bool(word & enabled),
                                               bool(word & homed), fault, times[j])))
        return out

    return poll


def _alarm(link: ModbusLink, a) -> str:
    """Fault text of a drive whose status shows its fault bit: its alarm code's name."""
    if "alarm" not in a.profile.registers:
        return "alarm"
    reg = a.profile.register("alarm", a.channel)
    code = decode(reg, link.read(a.name, a.unit, reg.table, reg.address, reg.words, "alarm"),
                  a.profile.word_order)
    return a.profile.alarms.get(code, f"alarm 0x{code:04X}")


def read_statuses(link: ModbusLink, axes) -> list[AxisStatus]:
    """AxisStatus of each axis: position and status word, as few reads per unit as allowed."""
    return link.poll(("status", *axes), lambda: _poller(link, axes, True))


def read_positions(link: ModbusLink, encoders) -> list[EncoderReading]:
    """EncoderReading of each encoder, as few reads per unit as the profile allows."""
    return link.poll(("position", *encoders), lambda: _poller(link, encoders, False))

