"""CiA 402-2, the drive side: the device control state machine driven by the controlword 0x6040
and reported in the statusword 0x6041, profile position and homing modes, on one plant axis."""
from __future__ import annotations

from enum import Enum

from canopen.sdo import SdoAbortedError

from fakes.canopen.node import ABORT_RANGE, ABORT_STATE, DRIVE_EDS, _Slave, _u


class State402(str, Enum):
    """The states of the CiA 402-2 state machine (a str: a state equals its name) and the
    statusword bits 0, 1, 2, 3, 5, 6 the device shows in each (bit 4, voltage enabled, is set
    while the power stage has voltage)."""

    NOT_READY_TO_SWITCH_ON = "NOT READY TO SWITCH ON"
    SWITCH_ON_DISABLED = "SWITCH ON DISABLED"
    READY_TO_SWITCH_ON = "READY TO SWITCH ON"
    SWITCHED_ON = "SWITCHED ON"
    OPERATION_ENABLED = "OPERATION ENABLED"
    QUICK_STOP_ACTIVE = "QUICK STOP ACTIVE"
    FAULT_REACTION_ACTIVE = "FAULT REACTION ACTIVE"
    FAULT = "FAULT"

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


NOT_READY, SOD, RTSO, SO, OE, QSA, FRA, FAULT = State402
STATE_BITS = {NOT_READY: 0x00, SOD: 0x40, RTSO: 0x31, SO: 0x33, OE: 0x37, QSA: 0x17,
              FRA: 0x0F, FAULT: 0x08}
PLANT_FAULT_CODES = {"stall": 0x8611, "limit": 0x8612}
MODE_PP, MODE_HOMING = 1, 6
HOMING_METHODS = frozenset({1, 2, 17, 18, 19, 20, 21, 22})


class Cia402Slave(_Slave):
    """A CiA 402 stepper drive in profile position / homing mode on one plant axis."""

    kind = "drive"

    def __init__(self, network, node_id, plant, role, faults=None, eds=DRIVE_EDS):
        super().__init__(network, node_id, eds, plant, role, faults)
        self.state = NOT_READY
        self._cw = 0
        self._ack = False
        self._buffered: tuple[int, float, float] | None = None   # target, speed, accel
        self._homing = False
        self._homing_error = False
        self._internal_limit = False
        self._target = 0
        self.error_code = 0
        self.cw_log: list[int] = []  # every controlword received (SDO or RPDO), for tests
        self._init_from_plant()
        self.state = SOD  # transition 1: automatic after initialisation

    def _init_from_plant(self) -> None:
        cfg = self.axis.config
        with self.plant.lock:
            self.store(0x6081, 0, int(cfg.max_speed))
            self.store(0x607F, 0, int(max(cfg.max_speed, cfg.pullout_speed)))
            self.store(0x6083, 0, int(cfg.accel))
            self.store(0x6084, 0, int(cfg.accel))
            if cfg.soft_min_steps is not None and cfg.soft_max_steps is not None:
                self.store(0x607D, 1, int(cfg.soft_min_steps))
                self.store(0x607D, 2, int(cfg.soft_max_steps))
            self._target = self.axis.position
            self.store(0x607A, 0, self._target)

    def reset(self, application: bool) -> None:
        super().reset(application)
        if application:
            self._leave_enabled()
            self.state = SOD
            self._cw = 0
            self._ack = False
            self._buffered = None
            self._homing = False
            self.error_code = 0
            self._init_from_plant()

    # -- plant ----------------------------------------------------------------------------
    def _leave_enabled(self) -> None:
        self.axis.stop()
        self.axis.disable()

    def inject_stall(self) -> None:
        self.axis.inject_stall()
        self.refresh()

    def raise_emcy(self, code: int) -> None:
        self._fault(code)

    def _fault(self, code: int) -> None:
        """Fault reaction (stop, power off) then Fault, with EMCY and 0x603F/0x1001 set."""
        if self.state in (FAULT, FRA):
            return
        if self.state == OE or self.state == QSA:
            self._leave_enabled()
        self.state = FAULT
        self.error_code = code
        self._homing = False
        self.store(0x1001, 0, 0x21 if code & 0xF000 == 0x8000 else 0x01)
        self.emcy(code)

    def refresh(self) -> None:
        with self.plant.lock:
            fault = self.axis.fault
            if fault in PLANT_FAULT_CODES and self.state not in (FAULT, FRA):
                self._fault(PLANT_FAULT_CODES[fault])
                return
            if self.state == QSA and not self.axis.moving and self.get_int(0x605A) in (1, 2, 3, 4):
                self._leave_enabled()
                self.state = SOD
            if self.state != OE:
                return
            if self._homing and not self.axis.moving:
                self._homing = False
                self._homing_error = not self.axis.homed
            if self._buffered is not None and not self.axis.moving:
                self._start_move(*self._buffered)
                self._buffered = None
                if not self._cw & 0x10:
                    self._ack = False

    def _profile(self) -> tuple[float, float]:
        """The set-point's profile as the drive takes it with the set-point: profile velocity
        0x6081 limited to the max profile velocity 0x607F, and profile acceleration 0x6083."""
        return (float(max(1, min(self.get_int(0x6081), self.get_int(0x607F)))),
                float(max(1, self.get_int(0x6083))))

    def _start_move(self, target: int, speed: float | None = None, accel: float | None = None) -> None:
        lo, hi = self.get_int(0x607D, 1), self.get_int(0x607D, 2)
        if speed is None or accel is None:
            speed, accel = self._profile()
        self._target = target
        self._internal_limit = not lo <= target <= hi
        if self._internal_limit or not self.axis.move_to(target, speed, accel):
            self._internal_limit = True

    # -- object hooks ---------------------------------------------------------------------
    def _on_read(self, index, subindex, od):
        if index == 0x6041:
            return self.statusword()
        if index in (0x6064, 0x6062):
            return self.axis.position
        if index == 0x606C:
            return int(self.axis.velocity)
        if index == 0x6061:
            return self.get_int(0x6060)
        if index == 0x603F:
            return self.error_code
        return None

    def _on_write(self, index, subindex, od, data):
        super()._on_write(index, subindex, od, data)
        if index == 0x6040:
            self.controlword(_u("<H", data))
        elif index == 0x6060:
            mode = _u("<b", data)
            if mode not in (MODE_PP, MODE_HOMING):
                raise SdoAbortedError(ABORT_RANGE)
            if self._homing and mode != MODE_HOMING:
                raise SdoAbortedError(ABORT_STATE)
        elif index == 0x6098:
            if _u("<b", data) not in HOMING_METHODS:
                raise SdoAbortedError(ABORT_RANGE)
        elif index in (0x6081, 0x6083, 0x6084, 0x6085):
            if _u("<I", data) == 0:
                raise SdoAbortedError(ABORT_RANGE)

    # -- CiA 402 state machine ----------------------------------------------------------------
    def statusword(self) -> int:
        """Statusword 0x6041 from the state and the plant (bits per CiA 402-2)."""
        with self.plant.lock:
            self.refresh()
            sw = STATE_BITS[self.state] | 0x0200  # bit 9 remote: controlled over the bus
            moving = self.axis.moving
            halted = bool(self._cw & 0x100)
            mode = self.get_int(0x6060)
            if self.state in (OE, QSA) and mode == MODE_HOMING:
                if not self._homing and not moving:
                    sw |= 0x0400
                if not self._homing and self.axis.homed and not self._homing_error:
                    sw |= 0x1000
                if self._homing_error:
                    sw |= 0x2000
            elif self.state in (OE, QSA):
                window = self.get_int(0x6067)
                if not moving and (halted or abs(self.axis.position - self._target) <= window
                                   or self._internal_limit):
                    sw |= 0x0400
                if self._ack:
                    sw |= 0x1000
            elif not moving:
                sw |= 0x0400
            if self._internal_limit and self.state in (OE, QSA):
                sw |= 0x0800
            return sw

    def controlword(self, cw: int) -> None:
        """Apply a controlword write: device control command, then the mode-specific bits."""
        with self.plant.lock:
            self.refresh()
            self.cw_log.append(cw)
            old, self._cw = self._cw, cw
            st = self.state
            if st == FAULT:
                if cw & 0x80 and not old & 0x80:  # transition 15: fault reset
                    self.axis.clear_fault()
                    self.error_code = 0
                    self.store(0x1001, 0, 0)
                    self.state = SOD
                    self.node.emcy.reset(0)
                return
            if st in (NOT_READY, FRA):
                return
            ev, qs, so, eo = cw & 0x02, cw & 0x04, cw & 0x01, cw & 0x08
            if not ev:                                   # disable voltage: 7, 9, 10, 12
                if st == OE or st == QSA:
                    self._leave_enabled()
                self.state = SOD
            elif not qs:                                 # quick stop: 7, 10, 11
                if st == OE:
                    self.axis.stop()
                    self.state = QSA
                elif st in (RTSO, SO):
                    self.state = SOD
            elif not so:                                 # shutdown: 2, 6, 8
                if st == OE:
                    self._leave_enabled()
                if st in (SOD, SO, OE):
                    self.state = RTSO
            elif not eo:                                 # switch on / disable operation: 3, 5
                if st == OE:
                    self._leave_enabled()
                if st in (RTSO, OE):
                    self.state = SO
            else:                                        # enable operation: 3+4, 4, 16
                if st in (RTSO, SO) or (st == QSA and self.get_int(0x605A) in (5, 6, 7, 8)):
                    if st != QSA:
                        self.axis.enable()
                        self._target = self.axis.position
                        self._buffered = None
                        self._internal_limit = False
                    self.state = OE
            if self.state == OE:
                self._mode_bits(old, cw)

    def _mode_bits(self, old: int, cw: int) -> None:
        rising = cw & ~old
        mode = self.get_int(0x6060)
        if mode == MODE_HOMING:
            if cw & 0x100:
                if self._homing:
                    self.axis.stop()
                    self._homing = False
                    self._homing_error = True
            elif rising & 0x10:
                self._homing_error = False
                self._homing = bool(self.axis.home())
                self._homing_error = not self._homing
            return
        if mode != MODE_PP:
            return
        halted = bool(cw & 0x100)
        if halted and rising & 0x100:
            self.axis.stop()
            self._buffered = None
        if rising & 0x10:
            value = self.get_int(0x607A)
            target = self._target + value if cw & 0x40 else value
            if halted:
                self._target = target
                self._ack = True
            elif cw & 0x20 or not self.axis.moving:
                self._start_move(target)
                self._ack = True
            elif self._buffered is None:
                self._buffered = (target, *self._profile())
                self._ack = True
        elif not cw & 0x10 and old & 0x10 and self._buffered is None:
            self._ack = False
        elif not halted and old & 0x100 and not rising & 0x10:
            # halt released without a new set-point: the positioning is continued
            if self.axis.position != self._target:
                self._start_move(self._target)
