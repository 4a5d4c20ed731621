"""What one emulated Zaber controller does with a command: the commands and settings of the
clause table in :mod:`fakes.zaber`, acting on the plant's axes. No framing and no I/O here
(:mod:`fakes.zaber.emulator` decodes the line and sends the reply).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from fakes.faults import FaultInjector

# Highest priority first (faults, then warnings, then notices), per the manual's ordering.
FLAG_PRIORITY = ("FF", "FD", "FQ", "FS", "FT", "FE", "FB", "WL", "WV", "WT", "WR", "NC", "NI", "NU")
VELOCITY_DATA_PER_USTEP_S = 1.6384
ACCEL_DATA_PER_USTEP_S2 = 1.6384 / 10000.0
INT32 = (-2**31, 2**31 - 1)
RESOLUTION = 64                 # microsteps per full step, the controllers' default
MAX_VELOCITY_DATA = RESOLUTION * 16384   # maxspeed / move vel bound (clause S7)
# The emulated products, by axis count: (name, deviceid). UNVERIFIED ids (clause D1).
PRODUCTS = {1: ("X-MCB1", 30221), 2: ("X-MCB2", 30222)}
FIRMWARE_VERSION = "7.38"       # a firmware-7 release (clause D2)
FIRMWARE_BUILD = 18347          # the fake's choice
SERIAL_BASE = 120000            # system.serial = SERIAL_BASE + address: unique on a chain
PACKET_SIZE_MAX = 80            # comm.packet.size.max (clause D5)
DEVICE_SETTINGS = ("deviceid", "version", "version.build", "system.serial", "system.axiscount",
                   "comm.checksum", "comm.alert", "comm.packet.size.max")
AXIS_SETTINGS = ("pos", "encoder.pos", "maxspeed", "accel", "resolution", "limit.min",
                 "limit.max", "peripheralid")


class Reject(Exception):
    """The command is refused: ``RJ`` with this reason as the data."""

    def __init__(self, reason: str):
        self.reason = reason


@dataclass
class AxisState:
    role: str
    maxspeed: int            # data units
    accel: int               # data units
    interrupted: bool = False
    alert_due: bool = False  # a motion started since the last alert: one is due when it ends


@dataclass
class Device:
    number: int
    axes: list[AxisState]
    faults: FaultInjector
    checksum_replies: bool = False
    alerts: bool = False
    extra: dict = field(default_factory=dict)

    @property
    def product(self) -> tuple[str, int]:
        return PRODUCTS[len(self.axes)]


def parse_int(raw: str) -> int:
    try:
        value = int(raw)
    except ValueError:
        raise Reject("BADDATA") from None
    if not INT32[0] <= value <= INT32[1]:
        raise Reject("BADDATA")
    return value


def limits(cfg) -> tuple[int, int]:
    """The axis travel (``limit.min``, ``limit.max``): the plant's soft limits, microsteps."""
    lo, hi = cfg.soft_min_steps, cfg.soft_max_steps
    return (INT32[0] if lo is None else int(lo), INT32[1] if hi is None else int(hi))


def apply_profile(ax, st: AxisState) -> None:
    """The drive's speed / acceleration settings are the plant's profile limits."""
    ax.config.max_speed = st.maxspeed / VELOCITY_DATA_PER_USTEP_S
    ax.config.accel = st.accel / ACCEL_DATA_PER_USTEP_S2


class DeviceModel:
    """Executes commands for the devices of one chain on ``plant`` (call with the plant's
    lock not held: each command takes it)."""

    def __init__(self, plant):
        self.plant = plant

    # -- flags -------------------------------------------------------------------------
    def scope(self, dev: Device, axis: int) -> list[AxisState]:
        if 1 <= axis <= len(dev.axes):
            return [dev.axes[axis - 1]]
        return list(dev.axes)

    def flags(self, st: AxisState) -> list[str]:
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

    def scope_flags(self, scope) -> list[str]:
        """Every flag of the axes in ``scope``, highest priority first."""
        return sorted({f for st in scope for f in self.flags(st)}, key=FLAG_PRIORITY.index)

    def top_flag(self, scope) -> str:
        flags = self.scope_flags(scope)
        return flags[0] if flags else "--"

    def busy(self, scope) -> bool:
        return any(self.plant.axes[st.role].moving for st in scope)

    # -- commands ----------------------------------------------------------------------
    def execute(self, dev: Device, axis: int, tokens: list[str]) -> str:
        if axis > len(dev.axes):
            raise Reject("BADAXIS")
        if not tokens:
            return "0"
        cmd, args = tokens[0], tokens[1:]
        scope = self.scope(dev, axis)
        with self.plant.lock:
            if cmd == "move":
                return self._move(scope, args)
            if cmd in ("stop", "estop"):
                if args:
                    raise Reject("BADDATA")
                self._stop(scope)
                return "0"
            if cmd == "home":
                if args:
                    raise Reject("BADDATA")
                self._require_enabled(scope)
                for st in scope:
                    self._interrupt(st)
                    self.plant.axes[st.role].home()
                    st.alert_due = True
                return "0"
            if cmd == "get":
                if not args:
                    raise Reject("BADDATA")
                return " ".join(self._get(dev, axis, scope, name) for name in args)
            if cmd == "set":
                if len(args) != 2:
                    raise Reject("BADDATA")
                self._set(dev, axis, scope, args[0], args[1])
                return "0"
            if cmd == "warnings":
                if args not in ([], ["clear"]):
                    raise Reject("BADDATA")
                flags = self.scope_flags(scope)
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
                raise Reject("BADDATA")
        raise Reject("BADCOMMAND")

    def _interrupt(self, st: AxisState) -> None:
        if self.plant.axes[st.role].moving:
            st.interrupted = True

    def _stop(self, scope) -> None:
        for st in scope:
            self._interrupt(st)
            self.plant.axes[st.role].stop()

    def _require_enabled(self, scope) -> None:
        if any(not self.plant.axes[st.role].enabled for st in scope):
            raise Reject("DRIVERDISABLED")

    def _move(self, scope, args) -> str:
        kind = args[0] if args else None
        speed = accel = None          # a move's own velocity / acceleration (clause C6)
        plans: list[tuple[AxisState, int]]
        if kind in ("min", "max"):
            if len(args) != 1:
                raise Reject("BADDATA")
            plans = [(st, limits(self.plant.axes[st.role].config)[kind == "max"]) for st in scope]
        elif kind in ("abs", "rel"):
            if not 2 <= len(args) <= 4:
                raise Reject("BADDATA")
            value = parse_int(args[1])
            if len(args) >= 3:
                v = parse_int(args[2])
                if not 1 <= v <= MAX_VELOCITY_DATA:
                    raise Reject("BADDATA")
                speed = v / VELOCITY_DATA_PER_USTEP_S
            if len(args) == 4:
                a = parse_int(args[3])
                if a < 1:
                    raise Reject("BADDATA")
                accel = a / ACCEL_DATA_PER_USTEP_S2
            plans = []
            for st in scope:
                ax = self.plant.axes[st.role]
                target = value if kind == "abs" else ax.position + value
                lo, hi = limits(ax.config)
                if not lo <= target <= hi:
                    raise Reject("BADDATA")
                plans.append((st, target))
        elif kind == "vel":
            if len(args) != 2:
                raise Reject("BADDATA")
            value = parse_int(args[1])
            if abs(value) > MAX_VELOCITY_DATA:
                raise Reject("BADDATA")
            plans = [(st, limits(self.plant.axes[st.role].config)[value > 0]) for st in scope]
            speed = abs(value) / VELOCITY_DATA_PER_USTEP_S
        else:
            raise Reject("BADCOMMAND")
        self._require_enabled(scope)      # data first, then state, as the device checks them
        if kind == "vel" and speed == 0.0:
            self._stop(scope)             # move vel 0: come to rest
            return "0"
        for st, target in plans:          # move vel: towards the travel limit at |v|, until stopped
            self._interrupt(st)
            self.plant.axes[st.role].move_to(int(target), speed, accel)
            st.alert_due = True
        return "0"

    def _encoder_pos(self, ax) -> int:
        """The encoder's position in microsteps: where the rotor is, zeroed where the counter
        was (power-on, then home), so a lost step shows as ``pos`` minus ``encoder.pos``."""
        ref = 0 if ax.homed else ax.config.power_on_offset_steps
        return int(round(ax.rotor_steps() + ref))

    def _get(self, dev: Device, axis: int, scope, name: str) -> str:
        if name in DEVICE_SETTINGS:
            if axis != 0:
                raise Reject("DEVICEONLY")
            product = dev.product
            return {"deviceid": str(product[1]), "version": FIRMWARE_VERSION,
                    "version.build": str(FIRMWARE_BUILD),
                    "system.serial": str(SERIAL_BASE + dev.number),
                    "system.axiscount": str(len(dev.axes)),
                    "comm.checksum": str(int(dev.checksum_replies)),
                    "comm.alert": str(int(dev.alerts)),
                    "comm.packet.size.max": str(PACKET_SIZE_MAX)}[name]
        if name not in AXIS_SETTINGS:
            raise Reject("BADCOMMAND")
        values = []
        for st in scope:
            ax = self.plant.axes[st.role]
            if name == "pos":
                values.append(ax.position)
            elif name == "encoder.pos":
                values.append(self._encoder_pos(ax))
            elif name == "maxspeed":
                values.append(st.maxspeed)
            elif name == "accel":
                values.append(st.accel)
            elif name == "resolution":
                values.append(RESOLUTION)
            elif name == "peripheralid":
                values.append(0)
            else:
                values.append(limits(ax.config)[name == "limit.max"])
        return " ".join(str(int(v)) for v in values)

    def _set(self, dev: Device, axis: int, scope, name: str, raw: str) -> None:
        value = parse_int(raw)
        if name in ("comm.checksum", "comm.alert"):
            if axis != 0:
                raise Reject("DEVICEONLY")
            if value not in (0, 1):
                raise Reject("BADDATA")
            if name == "comm.checksum":
                dev.checksum_replies = bool(value)
            else:                   # alerts are for motions that end from now on
                dev.alerts = bool(value)
                for st in dev.axes:
                    st.alert_due = st.alert_due and self.plant.axes[st.role].moving
            return
        if name not in ("maxspeed", "accel"):
            raise Reject("BADCOMMAND")
        if value <= 0 or (name == "maxspeed" and value > MAX_VELOCITY_DATA):
            raise Reject("BADDATA")
        for st in scope:
            setattr(st, name, value)
            apply_profile(self.plant.axes[st.role], st)
