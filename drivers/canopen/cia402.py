"""CiA 402-2: a drive in profile position mode (0x6060 = 1) and homing mode (6), driven through
the device control state machine (controlword 0x6040, statusword 0x6041)."""
from __future__ import annotations

import logging
import struct
from enum import Enum

from canopen.profiles.p402 import State402 as _P402

from drivers.base import Axis, AxisStatus, note_retry
from drivers.canopen.node import CIA402_EDS, _CanopenNode
from drivers.errors import (ConfigurationError, DeviceDisconnected, DeviceError, DeviceFault,
                            DeviceTimeout)
from drivers.params import CanopenParams, Cia402Params

log = logging.getLogger(__name__)

# CiA 402 controlword commands (bits 0..3, 7) and mode bits
CW_DISABLE_VOLTAGE, CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE_OP = 0x00, 0x06, 0x07, 0x0F
CW_QUICK_STOP, CW_FAULT_RESET = 0x02, 0x80
CW_NEW_SETPOINT, CW_IMMEDIATE, CW_HALT = 0x10, 0x20, 0x100
SW_TARGET_REACHED, SW_INTERNAL_LIMIT, SW_ACK, SW_HOMING_ERROR = 0x400, 0x800, 0x1000, 0x2000
MODE_PP, MODE_HOMING = 1, 6

EMCY_NAMES = {0x8611: "stall", 0x8612: "limit"}


class State402(str, Enum):
    """The states of the CiA 402 device control state machine, named as canopen's own
    ``canopen.profiles.p402.State402`` names them (a str: a state equals its name)."""

    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"
    UNKNOWN = "UNKNOWN"          # a statusword no state's mask matches

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


# canopen's tables (canopen.profiles.p402.State402), keyed by State402: the statusword mask and
# value of each state; the controlword of each transition (CiA 402-2 transitions 2..16; the
# automatic ones, 0/1/14, have no command); and the next state on the way to OPERATION
# ENABLED (through SWITCH ON DISABLED from QUICK STOP ACTIVE and FAULT)
SW_MASK: dict[State402, tuple[int, int]] = {State402(k): v for k, v in _P402.SW_MASK.items()}
TRANSITIONS: dict[tuple[State402, State402], int] = {
    (State402(a), State402(b)): cw for (a, b), cw in _P402.TRANSITIONTABLE.items() if a != "START"}
AUTOMATIC = frozenset({(State402.NOT_READY_TO_SWITCH_ON, State402.SWITCH_ON_DISABLED),
                       (State402.FAULT_REACTION_ACTIVE, State402.FAULT)})
NEXT_TOWARD_ENABLED: dict[State402, State402] = {
    State402(src): State402(dst)
    for cond, dst in _P402.NEXTSTATE2ANY.items()
    for src in ((cond,) if isinstance(cond, str) else cond) if src != "START"}
_MASKS = tuple((state, mask, bits) for state, (mask, bits) in SW_MASK.items())


def state_of(sw: int) -> State402:
    """The CiA 402 state a statusword shows (bits 0..3, 5, 6)."""
    for state, mask, bits in _MASKS:
        if sw & mask == bits:
            return state
    return State402.UNKNOWN


def fault_name(code: int) -> str:
    """Short fault text for an EMCY / 0x603F error code ("stall", "limit", "emcy 0x....")."""
    return EMCY_NAMES.get(code, f"emcy 0x{code:04X}")


class Cia402Axis(_CanopenNode, Axis):
    """A CiA 402 drive in profile position mode, positions in the drive's position units.

    Rig keys: ``interface``, ``channel``, ``bitrate`` (the bus; e.g. ``virtual``/``scanbench``,
    ``socketcan``/``can0``, ``slcan``/``/dev/ttyACM0``), ``node_id`` (required), ``eds``,
    ``sdo_timeout`` (s, 0.3), ``pdo_timeout`` (s, 0.1), ``retries`` (2), ``feedback``
    (``sync`` = SYNC + TPDO1, or ``sdo``), ``profile_velocity`` (units/s),
    ``profile_acceleration`` / ``profile_deceleration`` (units/s²), ``homing_method``
    (written to 0x6098 when given), ``state_timeout`` (clock s, 1.0), ``stop_timeout``
    (clock s to wait for standstill on close, 5.0), ``poll_interval`` (clock s, 0.002).

    A status's ``t`` is the rig-clock time the drive sampled it: by SYNC, when the drive
    received the SYNC (its send time, the link's ``latency_s`` and the SYNC frame's wire
    time: every drive on one SYNC shares it); by SDO, when the drive read the position actual
    value (the upload's answer less its frame's wire time), as for ``Cia406Encoder``.
    """

    PROFILE = 402
    DEFAULT_EDS = CIA402_EDS
    DRIVER = "cia402"

    def __init__(self, cfg: dict, *, name: str = "cia402", clock=None):
        self._mode: int | None = None
        self._cw = 0
        self._last_sw: int | None = None     # the last statusword seen (SDO or TPDO1)
        self._pending: int | None = None     # a set-point sent by RPDO, not yet acknowledged
        self._resent = 0                     # ... and how often it was sent again
        self._last_target: int | None = None
        self._homing = False
        self._homed = False
        super().__init__(cfg, name=name, clock=clock)

    def _take_params(self, p: CanopenParams) -> None:
        assert isinstance(p, Cia402Params)
        self._state_timeout, self._stop_timeout, self._poll = p.state_timeout, p.stop_timeout, p.poll_interval

    def _mapping(self) -> list[int]:
        return [0x60410010, 0x60640020]

    # RPDO1 (feedback "sync"): target position 0x607A, then the controlword 0x6040, applied in
    # that order on receipt (transmission type 255, event-driven: CiA 301 §7.5.2.35), so that
    # a move is one frame carrying the target and the new set-point edge (CiA 402-2 profile
    # position: the set-point is taken on the rising edge of bit 4 and acknowledged in
    # statusword bit 12 until bit 4 falls), not five confirmed SDO exchanges.
    RPDO1 = (0x607A0020, 0x60400010)

    def _map_rpdo1(self) -> None:
        if self._feedback != "sync":
            return
        cob = 0x200 + self.node_id
        self.download(0x1400, 1, cob | 0x80000000)   # invalid while remapping (CiA 301)
        self.download(0x1400, 2, 255, "<B")
        self.download(0x1600, 0, 0, "<B")
        for k, entry in enumerate(self.RPDO1, start=1):
            self.download(0x1600, k, entry)
        self.download(0x1600, 0, len(self.RPDO1), "<B")
        self.download(0x1400, 1, cob)
        self._rpdo_cob = cob

    def _rpdo(self, target: int, cw: int) -> None:
        """One RPDO1 frame (target, controlword): one transaction, unconfirmed by CAN itself;
        the statusword of the next TPDO1 shows whether the drive took it."""
        where = f"node {self.node_id} RPDO1 0x{self._rpdo_cob:03X}"
        self.link.transactions += 1
        try:
            self.link.network.send_message(self._rpdo_cob, struct.pack("<iH", target, cw))
        except Exception as exc:
            self.link.raise_if_dead(self.name, where)
            raise DeviceDisconnected(self.name, f"cannot send RPDO1: {exc}", where) from None
        self._cw = cw

    def _configure(self) -> None:
        for key, index in (("profile_velocity", 0x6081), ("profile_acceleration", 0x6083),
                           ("profile_deceleration", 0x6084)):
            value = getattr(self.params, key)      # a Cia402Params: bounds checked
            if value is not None:
                self.download(index, 0, value)
        homing = getattr(self.params, "homing_method", None)
        if homing is not None:
            self.download(0x6098, 0, homing, "<b")
        self._set_mode(MODE_PP)

    # -- helpers --------------------------------------------------------------------------------
    def statusword(self) -> int:
        """Statusword 0x6041 read over SDO now."""
        sw = self._last_sw = self.upload(0x6041, 0, "<H")
        return sw

    def _control(self, cw: int) -> None:
        self.download(0x6040, 0, cw, "<H")
        self._cw = cw

    def _fault_error(self, sw: int) -> DeviceFault:
        code = self.last_emcy[0] if self.last_emcy else None
        if code is None:
            try:
                code = self.upload(0x603F, 0, "<H")
            except DeviceError:
                code = 0
        return DeviceFault(self.name, f"drive in FAULT, error code 0x{code:04X} ({fault_name(code)})",
                           f"node {self.node_id} EMCY 0x{code:04X}")

    def _wait_sw(self, done, what: str, where_index: int = 0x6041) -> int:
        """Poll the statusword until ``done(sw)``; DeviceTimeout after ``state_timeout`` clock s."""
        t_end = self.clock.now() + self._state_timeout
        while True:
            sw = self.statusword()
            if done(sw):
                return sw
            if state_of(sw) == "FAULT" and what != "fault reset":
                raise self._fault_error(sw)
            if self.clock.now() >= t_end:
                raise DeviceTimeout(self.name, f"{what} not confirmed in {self._state_timeout:g} s "
                                    f"(statusword 0x{sw:04X}, {state_of(sw)})", self._where(where_index))
            self.clock.sleep(self._poll)

    def _set_mode(self, mode: int) -> None:
        if self._mode == mode:
            return
        self.download(0x6060, 0, mode, "<b")
        t_end = self.clock.now() + self._state_timeout
        while self.upload(0x6061, 0, "<b") != mode:
            if self.clock.now() >= t_end:
                raise DeviceTimeout(self.name, f"mode of operation {mode} not confirmed", self._where(0x6061))
            self.clock.sleep(self._poll)
        self._mode = mode

    # -- Axis ---------------------------------------------------------------------------------
    def reset_fault(self) -> None:
        """Fault reset (rising edge of controlword bit 7): Fault → Switch on disabled."""
        self._control(CW_DISABLE_VOLTAGE)
        self._control(CW_FAULT_RESET)
        self._wait_sw(lambda s: state_of(s) != "FAULT", "fault reset")
        self._control(CW_DISABLE_VOLTAGE)
        self.last_emcy = None
        self._homed = False  # a fault (stall) may have lost the position

    def enable(self) -> None:
        """Walk the state machine to Operation enabled (resetting a fault first)."""
        sw = self.statusword()
        if state_of(sw) == "OPERATION ENABLED":
            return
        if state_of(sw) in ("FAULT", "FAULT REACTION ACTIVE"):
            if state_of(sw) == "FAULT REACTION ACTIVE":
                sw = self._wait_sw(lambda s: state_of(s) == "FAULT", "fault reaction")
            self.reset_fault()
        # walk the transition table (canopen's): the next state toward OPERATION ENABLED and
        # the controlword that takes the drive there, or wait for an automatic transition
        for _ in range(len(NEXT_TOWARD_ENABLED) + 2):
            state = state_of(self.statusword())
            if state is State402.OPERATION_ENABLED:
                break
            nxt = NEXT_TOWARD_ENABLED.get(state)
            if nxt is None or state in (State402.FAULT, State402.FAULT_REACTION_ACTIVE):
                raise DeviceFault(self.name, f"cannot enable from state {state}", self._where(0x6041))
            if (state, nxt) in AUTOMATIC:
                self._wait_sw(lambda s, t=state: state_of(s) != t, "initialisation")
                continue
            self._control(TRANSITIONS[(state, nxt)])
            what = "disable voltage" if state is State402.QUICK_STOP_ACTIVE else f"transition to {nxt}"
            self._wait_sw(lambda s, t=nxt: state_of(s) == t, what)
        else:
            sw = self.statusword()
            if state_of(sw) != "OPERATION ENABLED":
                raise DeviceTimeout(self.name, f"state machine did not reach OPERATION ENABLED "
                                    f"(statusword 0x{sw:04X}, {state_of(sw)})", self._where(0x6041))
        self._homing = False

    def disable(self) -> None:
        """Stop (halt), then Shutdown: power stage off (Ready to switch on)."""
        sw = self.statusword()
        if state_of(sw) == "OPERATION ENABLED":
            self.stop()
        if state_of(sw) in ("OPERATION ENABLED", "SWITCHED ON", "QUICK STOP ACTIVE"):
            self._control(CW_SHUTDOWN if state_of(sw) != "QUICK STOP ACTIVE" else CW_DISABLE_VOLTAGE)
            self._wait_sw(lambda s: state_of(s) in ("READY TO SWITCH ON", "SWITCH ON DISABLED"), "shutdown")

    def _require_enabled(self, what: str, sw: int | None = None) -> None:
        if sw is None:
            sw = self.statusword()
        state = state_of(sw)
        if state in ("FAULT", "FAULT REACTION ACTIVE"):
            raise self._fault_error(sw)
        if state != "OPERATION ENABLED":
            raise DeviceFault(self.name, f"cannot {what}: drive is {state}, not OPERATION ENABLED",
                              self._where(0x6040))

    def move_to(self, steps: int, speed: float | None = None) -> None:
        """Profile position move to ``steps`` (0x607A + new set-point handshake); no wait."""
        if speed is not None:
            raise self.unsupported_speed()
        steps = int(steps)
        if not -2**31 <= steps < 2**31:
            raise ConfigurationError(self.name, f"target {steps} outside INTEGER32", self._where(0x607A))
        if self._feedback == "sync":
            self._check_open(self._where(0x607A))
            self.link.move_axes([self], [steps])   # RPDO1, then one SYNC shows it taken
            return
        self._require_enabled("move")
        self._set_mode(MODE_PP)
        self.download(0x607A, 0, steps, "<i")
        base = CW_ENABLE_OP | CW_IMMEDIATE
        if self._cw & CW_NEW_SETPOINT:  # the handshake needs a rising edge
            self._control(base)
        self._control(base | CW_NEW_SETPOINT)
        sw = self._wait_sw(lambda s: s & SW_ACK, "set-point acknowledge", 0x6040)
        self._control(base)
        if sw & SW_INTERNAL_LIMIT:
            raise DeviceFault(self.name, f"target {steps} refused: internal limit active "
                              "(outside the software position limits 0x607D)", self._where(0x607A))

    def _start_setpoint(self, steps: int) -> None:
        """Send a move's set-point by RPDO1 (``feedback = "sync"``; :meth:`CanLink.move_axes`
        confirms it). Checked first against the state the last statusword showed (the bench
        polls before every move; read over SDO when none was seen yet): a fault since then
        shows in the confirming TPDO1."""
        steps = int(steps)
        if not -2**31 <= steps < 2**31:
            raise ConfigurationError(self.name, f"target {steps} outside INTEGER32", self._where(0x607A))
        self._check_open(self._where(0x607A))
        self._require_enabled("move", self._last_sw)
        self._set_mode(MODE_PP)
        self._resent = 0
        self._send_setpoint(steps)

    def _raise_move_fault(self, fault: str) -> None:
        """The DeviceFault of a set-point whose confirming status shows ``fault``."""
        sw = self._last_sw or 0
        if state_of(sw) in ("FAULT", "FAULT REACTION ACTIVE"):
            raise self._fault_error(sw)
        raise DeviceFault(self.name, fault, self._where(0x607A))

    def _send_setpoint(self, steps: int) -> None:
        """The set-point by RPDO1: bit 4 low first if it is still high from the last one (the
        drive takes a set-point on its rising edge), then high with the target."""
        base = CW_ENABLE_OP | CW_IMMEDIATE
        self._pending = None
        self._last_target = steps
        if self._cw & CW_NEW_SETPOINT:
            self._rpdo(steps, base)
        self._rpdo(steps, base | CW_NEW_SETPOINT)
        self._pending = steps

    def _check_setpoint(self, sw: int, state: State402) -> tuple[bool, str | None]:
        """(still on its way, fault) of a set-point sent by RPDO, from a statusword: taken
        when bit 12 shows it (refused if bit 11, internal limit, shows too); not taken by an
        enabled drive, sent again (class ``verify``: the status showed it did not run) up
        to ``retries`` times; otherwise a fault."""
        target = self._pending
        if target is None or self._mode != MODE_PP:
            return False, None
        if sw & SW_ACK:
            self._pending = None
            if sw & SW_INTERNAL_LIMIT:
                return False, (f"target {target} refused: internal limit active (outside the "
                               "software position limits 0x607D)")
            return False, None
        if state != "OPERATION ENABLED":
            self._pending = None
            return False, f"set-point {target} not taken: drive is {state}"
        if self._resent >= self._retries:
            self._pending = None
            return False, f"set-point {target} not acknowledged after {self._resent + 1} RPDOs"
        self._resent += 1
        self.link.stats["retries"] += 1
        note_retry(self.link, f"{self.name} [node {self.node_id} RPDO1]: set-point {target} not "
                   f"acknowledged (statusword 0x{sw:04X}); sent again")
        self._send_setpoint(target)
        return True, None

    def home(self) -> None:
        """Start homing (0x6060 = 6, method 0x6098, start bit 4); poll ``status()``."""
        self._require_enabled("home")
        self._set_mode(MODE_HOMING)
        self._control(CW_ENABLE_OP)
        self._control(CW_ENABLE_OP | CW_NEW_SETPOINT)
        self._pending = None
        self._homing = True
        self._homed = False

    def stop(self) -> None:
        """Halt (controlword bit 8): decelerate at the profile deceleration, stay enabled."""
        sw = self.statusword()
        self._pending = None
        if state_of(sw) != "OPERATION ENABLED":
            return
        self._control((self._cw & ~CW_NEW_SETPOINT) | CW_ENABLE_OP | CW_HALT)

    def quick_stop(self) -> None:
        """Quick stop (controlword 0x0002): stop at the quick stop deceleration."""
        self._control(CW_QUICK_STOP)

    def _status_from(self, data: bytes, t: float) -> AxisStatus:
        """The status of a TPDO1's data (statusword, position), sampled at ``t``."""
        sw, pos = struct.unpack("<Hi", data)
        return self._status(sw, pos, t)

    def _status(self, sw: int, pos: int, t: float) -> AxisStatus:
        self._last_sw = sw
        state = state_of(sw)
        enabled = state == "OPERATION ENABLED"
        fault = None
        pending = False
        if self._pending is not None:
            pending, fault = self._check_setpoint(sw, state)
        if state in ("FAULT", "FAULT REACTION ACTIVE"):
            code = self.last_emcy[0] if self.last_emcy else None
            if code is None:  # the EMCY was lost: ask the drive (0x603F error code)
                try:
                    code = self.upload(0x603F, 0, "<H")
                except DeviceError:
                    code = None
            fault = fault_name(code) if code else "fault"
            self._pending = None
            self._homing = False
            self._homed = False
        moving = pending or (enabled and not sw & SW_TARGET_REACHED)
        if self._homing and enabled and self._mode == MODE_HOMING and sw & SW_TARGET_REACHED:
            self._homing = False
            self._homed = bool(sw & SW_ACK) and not sw & SW_HOMING_ERROR
            if sw & SW_HOMING_ERROR:
                fault = "homing error"
        if state == "QUICK STOP ACTIVE":
            moving = not sw & SW_TARGET_REACHED
        return AxisStatus(position=pos, moving=moving, enabled=enabled, homed=self._homed,
                          fault=fault, t=t)

    def status(self) -> AxisStatus:
        """Statusword and position actual value: one SYNC + TPDO1 (or two SDO uploads)."""
        if self._feedback == "sync":
            self._check_open(f"node {self.node_id} TPDO1 0x{self._cob:03X}")
            got, t = self.link.sync_stamped([self._cob], self._pdo_timeout, self._retries)
            return self._status_from(got[self._cob], t)
        sw = self.statusword()
        pos, t = self.upload_stamped(0x6064, 0, "<i")
        return self._status(sw, pos, t)

    def position(self) -> int:
        """Position actual value 0x6064 (one SDO upload with ``feedback = "sdo"``)."""
        if self._feedback == "sdo":
            return self.upload(0x6064, 0, "<i")
        return self.status().position

    def _shutdown(self) -> None:
        """Close: halt, wait (clock) for standstill, quick stop if still moving, then disable."""
        try:
            sw = self.statusword()
            if state_of(sw) == "OPERATION ENABLED":
                self.stop()
                t_end = self.clock.now() + self._stop_timeout
                while not self.statusword() & SW_TARGET_REACHED:
                    if self.clock.now() >= t_end:
                        self.quick_stop()
                        break
                    self.clock.sleep(max(self._poll, 0.01))
            if state_of(self.statusword()) in ("OPERATION ENABLED", "SWITCHED ON", "READY TO SWITCH ON",
                                               "QUICK STOP ACTIVE"):
                self._control(CW_DISABLE_VOLTAGE)
        except DeviceError as exc:
            log.warning("%s: could not stop the drive on close: %s", self.name, exc)
