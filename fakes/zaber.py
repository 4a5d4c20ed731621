"""A Zaber ASCII-protocol device (one or more daisy-chained controllers) on a PTY.

Written from Zaber's *ASCII Protocol Manual* (firmware 7; zaber.com/protocol-manual,
sections "Message Format" (command / reply messages, message IDs, checksums),
"Warning Flags", "Reply Flags" / rejection reasons, "Physical Units" and the command
and setting references), as a device maker would; it shares no code with the driver.

Wire format served here::

    /[device] [axis] [id] command [data...][:CC]\\n      (any of \\r, \\n, \\r\\n ends a command)
    @dd a [id] OK|RJ BUSY|IDLE FLAG data[:CC]\\r\\n

* ``device`` 0 (or omitted) addresses every device on the chain, each answering for
  itself; ``axis`` 0 (or omitted) addresses the whole device: motion commands then act
  on every axis, ``get pos`` answers one value per axis.
* ``:CC`` is the LRC of the bytes between the leading ``/`` (or ``@``) and the ``:``:
  the two's complement of their 8-bit sum, two upper-case hex digits. A command whose
  checksum is wrong is dropped without reply (the fake's choice, not checked against a
  device; a driver sees a timeout). Replies carry a checksum when the command did, or
  when the device setting ``comm.checksum`` is 1 (the first rule is also the fake's).
* ``FLAG`` is the highest-priority warning of the axis (of all axes for axis 0), ``--``
  when none: faults ``F*`` above warnings ``W*`` above notices ``N*``. The flags derive
  from the plant: ``FS`` stalled (latched until ``warnings clear``), ``FE`` limit error,
  ``FD`` driver disabled, ``WR`` no reference position (not homed), ``NI`` a movement
  was interrupted (by ``stop``/``estop`` or a new move; cleared by ``warnings clear``).
* Rejections (``RJ``, data = reason): ``BADCOMMAND``, ``BADDATA``, ``BADAXIS``,
  ``DEVICEONLY``, ``DRIVERDISABLED``, ``AGAIN`` (the injected "exception" fault: not
  executed, send again).

Commands: (empty), ``move abs|rel N``, ``stop``, ``estop``, ``home``, ``get S [S...]``,
``set S N``, ``warnings [clear]``, ``driver enable|disable``. Settings: ``pos``,
``maxspeed`` (data = microsteps/s x 1.6384), ``accel`` (data = microsteps/s^2 x
1.6384 / 10000), ``resolution``, ``limit.min``, ``limit.max`` (axis scope);
``system.axiscount``, ``comm.checksum``, ``deviceid`` (device scope). Anything else is
``RJ ... BADCOMMAND``: the fake implements a subset and says so.

Fault injection: one :class:`~fakes.faults.FaultInjector` per emulated device, asked
once per request addressed to it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

from fakes.faults import FaultInjector
from fakes.pty import PtyPort

FAULT_KINDS = ("latency", "no_answer", "garble", "bad_crc", "exception", "disconnect", "stall")
# Highest priority first (faults, then warnings, then notices), per the manual's ordering.
FLAG_PRIORITY = ("FF", "FD", "FQ", "FS", "FT", "FE", "FB", "WL", "WV", "WT", "WR", "NC", "NI", "NU")
VELOCITY_DATA_PER_USTEP_S = 1.6384
ACCEL_DATA_PER_USTEP_S2 = 1.6384 / 10000.0
DEVICE_ID = 30222          # a two-axis controller's device id, for ``get deviceid``
INT32 = (-2**31, 2**31 - 1)


def lrc(body: bytes) -> int:
    """Zaber ASCII checksum: two's complement of the 8-bit sum of ``body``."""
    return (-sum(body)) & 0xFF


@dataclass
class _AxisState:
    role: str
    maxspeed: int            # data units
    accel: int               # data units
    interrupted: bool = False


@dataclass
class _Device:
    number: int
    axes: list[_AxisState]
    faults: FaultInjector
    checksum_replies: bool = False
    extra: dict = field(default_factory=dict)


class _Reject(Exception):
    def __init__(self, reason: str):
        self.reason = reason


class ZaberEmulator(PtyPort):
    """Zaber ASCII devices on one PTY. ``devices`` maps a device address to the plant
    axis roles of its axes 1..N, e.g. ``{1: ("ns", "ew")}`` (one two-axis controller,
    the default) or ``{1: ("ns",), 2: ("ew",)}`` (two daisy-chained single-axis drives)."""

    name = "zaber"

    def __init__(self, plant, devices: dict[int, tuple[str, ...]] | None = None,
                 faults: dict[int, FaultInjector] | None = None, seed: int = 0):
        devices = devices or {1: ("ns", "ew")}
        faults = faults or {}
        for number, roles in devices.items():     # validate before opening the PTY
            if not 1 <= number <= 99:
                raise ValueError(f"zaber fake: device address must be 1..99, got {number}")
            if not 1 <= len(roles) <= 9:
                raise ValueError(f"zaber fake: device {number} needs 1..9 axes, got {len(roles)}")
            for role in roles:
                if role not in plant.axes:
                    raise ValueError(f"zaber fake: no plant axis {role!r} (have {', '.join(plant.axes)})")
        super().__init__()
        self.plant = plant
        self.devices: dict[int, _Device] = {}
        for number, roles in sorted(devices.items()):
            axes = []
            for role in roles:
                cfg = plant.axes[role].config
                axes.append(_AxisState(role, round(cfg.max_speed * VELOCITY_DATA_PER_USTEP_S),
                                       max(1, round(cfg.accel * ACCEL_DATA_PER_USTEP_S2))))
            inj = faults.get(number) or FaultInjector(device=f"zaber-{number}", seed=seed + number)
            self.devices[number] = _Device(number, axes, inj)
        self.requests = 0

    @property
    def faults(self) -> dict[int, FaultInjector]:
        """The fault injector of each emulated device, by address."""
        return {n: d.faults for n, d in self.devices.items()}

    # -- framing ---------------------------------------------------------------
    def handle_line(self, line: bytes) -> None:
        start = line.find(b"/")
        if start < 0:
            return                      # not a command: devices ignore it
        body = line[start + 1:]
        checksum = False
        if b":" in body:
            body, _, cc = body.rpartition(b":")
            try:
                ok = len(cc) == 2 and (sum(body) + int(cc, 16)) & 0xFF == 0
            except ValueError:
                ok = False
            if not ok:
                return                  # corrupted command: dropped, no reply
            checksum = True
        try:
            text = body.decode("ascii")
        except UnicodeDecodeError:
            return
        tokens = text.split()
        nums: list[int] = []
        while tokens and len(nums) < 3 and tokens[0].isdigit():
            nums.append(int(tokens.pop(0)))
        address = nums[0] if nums else 0
        axis = nums[1] if len(nums) > 1 else 0
        msg_id = nums[2] if len(nums) > 2 else None
        targets = [d for n, d in self.devices.items() if address in (0, n)]
        for dev in targets:
            self.requests += 1
            self._answer(dev, axis, msg_id, tokens, checksum, bad_id=msg_id is not None and msg_id > 99)
            if self.disconnected:
                return

    def _answer(self, dev: _Device, axis: int, msg_id, tokens, checksum: bool, bad_id: bool) -> None:
        decision = dev.faults.decide(FAULT_KINDS)
        if "disconnect" in decision:
            self.disconnect()
            return
        if "no_answer" in decision:
            return
        ok, data = True, "0"
        if "exception" in decision:
            ok, data = False, "AGAIN"
        else:
            try:
                if bad_id:
                    raise _Reject("BADMESSAGEID")
                data = self._execute(dev, axis, tokens)
            except _Reject as rej:
                ok, data = False, rej.reason
        scope = self._scope(dev, axis)
        if "stall" in decision:
            with self.plant.lock:
                for st in scope:
                    self.plant.axes[st.role].inject_stall()
        if "latency" in decision:
            time.sleep(decision.latency_s)   # real time: the driver's timeout is under test
        with self.plant.lock:
            busy = any(self.plant.axes[st.role].moving for st in scope)
            flag = self._top_flag(scope)
        fields = [f"{dev.number:02d}", str(axis)]
        if msg_id is not None and not bad_id:
            fields.append(f"{msg_id:02d}")
        fields += ["OK" if ok else "RJ", "BUSY" if busy else "IDLE", flag, data]
        body = " ".join(fields).encode("ascii")
        if "bad_crc" in decision:
            body += b":%02X" % ((lrc(body) + 0x5A) & 0xFF)
        elif checksum or dev.checksum_replies:
            body += b":%02X" % lrc(body)
        message = b"@" + body
        if "garble" in decision:       # line noise: hits the text and its checksum, not the line end
            message = dev.faults.garble(message)
        self.send(message + b"\r\n")

    # -- device model ----------------------------------------------------------
    def _scope(self, dev: _Device, axis: int) -> list[_AxisState]:
        if 1 <= axis <= len(dev.axes):
            return [dev.axes[axis - 1]]
        return list(dev.axes)

    def _flags(self, st: _AxisState) -> list[str]:
        ax = self.plant.axes[st.role]
        flags = []
        fault = ax.fault
        if fault == "stall":
            flags.append("FS")
        elif fault == "limit":
            flags.append("FE")
        elif fault not in (None, "disabled", "soft_limit"):   # those two: FD / a rejected move
            flags.append("FF")
        if not ax.enabled:
            flags.append("FD")
        if not ax.homed:
            flags.append("WR")
        if st.interrupted:
            flags.append("NI")
        return flags

    def _scope_flags(self, scope) -> list[str]:
        """Every flag of the axes in ``scope``, highest priority first."""
        return sorted({f for st in scope for f in self._flags(st)}, key=FLAG_PRIORITY.index)

    def _top_flag(self, scope) -> str:
        flags = self._scope_flags(scope)
        return flags[0] if flags else "--"

    def _execute(self, dev: _Device, axis: int, tokens: list[str]) -> str:
        if axis > len(dev.axes):
            raise _Reject("BADAXIS")
        if not tokens:
            return "0"
        cmd, args = tokens[0], tokens[1:]
        scope = self._scope(dev, axis)
        with self.plant.lock:
            if cmd == "move":
                return self._move(scope, args)
            if cmd in ("stop", "estop"):
                if args:
                    raise _Reject("BADDATA")
                for st in scope:
                    ax = self.plant.axes[st.role]
                    if ax.moving:
                        st.interrupted = True
                    ax.stop()
                return "0"
            if cmd == "home":
                if args:
                    raise _Reject("BADDATA")
                self._require_enabled(scope)
                for st in scope:
                    self.plant.axes[st.role].home()
                return "0"
            if cmd == "get":
                if not args:
                    raise _Reject("BADDATA")
                return " ".join(self._get(dev, axis, scope, name) for name in args)
            if cmd == "set":
                if len(args) != 2:
                    raise _Reject("BADDATA")
                self._set(dev, axis, scope, args[0], args[1])
                return "0"
            if cmd == "warnings":
                if args not in ([], ["clear"]):
                    raise _Reject("BADDATA")
                flags = self._scope_flags(scope)
                if args == ["clear"]:
                    for st in scope:
                        st.interrupted = False
                        ax = self.plant.axes[st.role]
                        if ax.fault is not None:
                            ax.clear_fault()
                return " ".join([f"{len(flags):02d}", *flags])
            if cmd == "driver":
                if args == ["enable"]:
                    for st in scope:
                        self.plant.axes[st.role].enable()
                    return "0"
                if args == ["disable"]:
                    for st in scope:
                        self.plant.axes[st.role].stop()
                        self.plant.axes[st.role].disable()
                    return "0"
                raise _Reject("BADDATA")
        raise _Reject("BADCOMMAND")

    def _require_enabled(self, scope) -> None:
        if any(not self.plant.axes[st.role].enabled for st in scope):
            raise _Reject("DRIVERDISABLED")

    def _move(self, scope, args) -> str:
        if len(args) != 2 or args[0] not in ("abs", "rel"):
            raise _Reject("BADCOMMAND" if not args or args[0] not in ("abs", "rel") else "BADDATA")
        value = _int(args[1])
        targets = []
        for st in scope:
            ax = self.plant.axes[st.role]
            target = value if args[0] == "abs" else ax.position + value
            lo, hi = _limits(ax.config)
            if not lo <= target <= hi:
                raise _Reject("BADDATA")
            targets.append((st, ax, target))
        self._require_enabled(scope)      # data first, then state, as the device checks them
        for st, ax, target in targets:
            if ax.moving:
                st.interrupted = True
            ax.move_to(int(target))
        return "0"

    def _get(self, dev: _Device, axis: int, scope, name: str) -> str:
        if name in ("system.axiscount", "comm.checksum", "deviceid"):
            if axis != 0:
                raise _Reject("DEVICEONLY")
            return {"system.axiscount": str(len(dev.axes)),
                    "comm.checksum": str(int(dev.checksum_replies)),
                    "deviceid": str(DEVICE_ID)}[name]
        values = []
        for st in scope:
            ax = self.plant.axes[st.role]
            if name == "pos":
                values.append(ax.position)
            elif name == "maxspeed":
                values.append(st.maxspeed)
            elif name == "accel":
                values.append(st.accel)
            elif name == "resolution":
                values.append(64)
            elif name in ("limit.min", "limit.max"):
                values.append(_limits(ax.config)[name == "limit.max"])
            else:
                raise _Reject("BADCOMMAND")
        return " ".join(str(int(v)) for v in values)

    def _set(self, dev: _Device, axis: int, scope, name: str, raw: str) -> None:
        value = _int(raw)
        if name == "comm.checksum":
            if axis != 0:
                raise _Reject("DEVICEONLY")
            if value not in (0, 1):
                raise _Reject("BADDATA")
            dev.checksum_replies = bool(value)
            return
        if name not in ("maxspeed", "accel"):
            raise _Reject("BADCOMMAND")
        if value <= 0:
            raise _Reject("BADDATA")
        for st in scope:
            setattr(st, name, value)
            _apply_profile(self.plant.axes[st.role], st)


def _int(raw: str) -> int:
    try:
        value = int(raw)
    except ValueError:
        raise _Reject("BADDATA") from None
    if not INT32[0] <= value <= INT32[1]:
        raise _Reject("BADDATA")
    return value


def _limits(cfg) -> tuple[int, int]:
    """The axis travel (``limit.min``, ``limit.max``): the plant's soft limits, microsteps."""
    lo, hi = cfg.soft_min_steps, cfg.soft_max_steps
    return (INT32[0] if lo is None else int(lo), INT32[1] if hi is None else int(hi))


def _apply_profile(ax, st: _AxisState) -> None:
    """The drive's speed / acceleration settings are the plant's profile limits."""
    ax.config.max_speed = st.maxspeed / VELOCITY_DATA_PER_USTEP_S
    ax.config.accel = st.accel / ACCEL_DATA_PER_USTEP_S2
