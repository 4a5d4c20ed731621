"""Register maps of the emulated Modbus devices, written from the makers' documents.

Each model answers register and coil requests by acting on the plant *live*: a read of a
position register reads ``plant.axes[role]`` now, a write of a trigger starts the move.
These maps are implemented from the manuals (cited per class), independently of the
driver profiles in ``drivers/profiles`` — the fake never reads those — so that a typo in a
profile shows up as a wrong value or an exception response in the tests.

Each model lists the function codes its manual gives (``function_codes``) and the name of the
driver profile written from the same manual (``profile``, a name only: the fake reads no
profile); the server refuses every other code with exception 1 before the model is asked
(:mod:`fakes.modbus_pdu`, clause table in fakes/MODBUS.md).

Return convention: a read returns a list of ints/bools, or an int Modbus exception code
(1 illegal function, 2 illegal data address, 3 illegal data value); a write returns None
or an exception code.
"""
from __future__ import annotations

ILLEGAL_FUNCTION, ILLEGAL_ADDRESS, ILLEGAL_VALUE = 1, 2, 3


def _split32(value: int) -> tuple[int, int]:
    raw = int(value) & 0xFFFFFFFF
    return raw >> 16, raw & 0xFFFF


def _join32(hi: int, lo: int) -> int:
    raw = ((hi & 0xFFFF) << 16) | (lo & 0xFFFF)
    return raw - (1 << 32) if raw >= 1 << 31 else raw


def rpm_speed(ax, rpm: int, pulses_per_rev: int) -> float:
    """The plant speed (steps/s) of a drive's ``rpm`` at ``pulses_per_rev``, at most the
    plant's ``max_speed`` (the rig's top speed: see MODBUS.md clause 7, a leniency kept)."""
    return min(rpm * pulses_per_rev / 60.0, ax.config.max_speed)


class DeviceModel:
    """Base: a device on one unit id, acting on plant axes by role."""

    model = ""
    profile = ""
    function_codes: frozenset[int] = frozenset()
    roles_needed = 1
    is_drive = False

    def __init__(self, plant, roles, unit: int):
        self.plant = plant
        self.roles = tuple(roles)
        self.unit = unit
        if len(self.roles) != self.roles_needed:
            raise ValueError(f"{self.model} on unit {unit} needs {self.roles_needed} plant axis "
                             f"role(s), got {self.roles}")
        for r in self.roles:
            if r not in plant.axes:
                raise ValueError(f"{self.model} on unit {unit}: no plant axis {r!r}")

    @property
    def axis(self):
        return self.plant.axes[self.roles[0]]

    def read_registers(self, address: int, count: int):  # FC03
        return ILLEGAL_FUNCTION

    def read_input_registers(self, address: int, count: int):  # FC04
        return ILLEGAL_FUNCTION

    def write_registers(self, address: int, values: list[int], single: bool):  # FC06 / FC16
        return ILLEGAL_FUNCTION

    def read_coils(self, address: int, count: int):  # FC01
        return ILLEGAL_FUNCTION

    def write_coil(self, address: int, value: bool):  # FC05
        return ILLEGAL_FUNCTION


class LeadshineCS2RS(DeviceModel):
    """Leadshine CS2RS RS485 closed-loop stepper drive (CS2RS user manual §4.2–4.5).

    Every parameter is 32-bit in two registers, high word first. Implemented:
    Pr0.00 pulse/rev 0x0000/0x0001; Pr0.07 forced enable 0x000E/0x000F (write 1 enables);
    motion status word 0x1003 (bit 0 fault, 1 enabled, 2 running, 4 command completed,
    5 path completed, 6 homing completed); control word 0x1801 (0x1111 reset alarm, 0x2211
    save parameters, 0x2244 save mapping); command position 0x602A (high) / 0x602B (low);
    Pr8.02 trigger 0x6002 (write 0x1P run path P — only PR0 exists here —, 0x20 home, 0x40
    emergency stop; read 0x000P completed / 0x010P running); PR0 block 0x6200..0x6207 (mode,
    position high, position low, rpm, accel, decel, delay, trigger = Pr8.02); register
    mapping: up to 10 addresses written at 0x0F10.. (an address that is not a parameter is
    refused, exception 3), read back in order at 0x0F00..
    Anything else is an illegal data address (exception 2).
    """

    model = "leadshine-cs2rs"
    profile = "leadshine_cs2rs"
    function_codes = frozenset({0x03, 0x06, 0x10})     # manual §4.2
    is_drive = True
    MAP_SLOTS = 10

    def __init__(self, plant, roles, unit):
        super().__init__(plant, roles, unit)
        # Pr0.00 pulses per revolution, as commissioned for the bench: the plant's microsteps
        hi, lo = _split32(self.axis.config.steps_per_rev)
        self.params = {0x0000: hi, 0x0001: lo, 0x000E: 0, 0x000F: 0}
        self.pr0 = [0x0001, 0, 0, 600, 100, 100, 0, 0]
        self.mapped = [0] * self.MAP_SLOTS
        self.last_path = 0

    def _status(self) -> int:
        ax = self.axis
        moving = ax.moving
        word = 0
        word |= 1 if ax.fault is not None else 0
        word |= 2 if ax.enabled else 0
        word |= 4 if moving else 0
        word |= 0 if moving else (0x10 | 0x20)
        word |= 0x40 if ax.homed else 0
        return word

    def _reg(self, a: int):
        if a in self.params:
            if a == 0x000F:
                return 1 if self.axis.enabled else 0
            return self.params[a]
        if a == 0x1003:
            return self._status()
        if a in (0x602A, 0x602B):
            hi, lo = _split32(self.axis.position)
            return hi if a == 0x602A else lo
        if a == 0x6002:
            return (0x0100 if self.axis.moving else 0) | self.last_path
        if 0x6200 <= a <= 0x6207:
            return self.pr0[a - 0x6200]
        if 0x0F10 <= a < 0x0F10 + self.MAP_SLOTS:
            return self.mapped[a - 0x0F10]
        if 0x0F00 <= a < 0x0F00 + self.MAP_SLOTS:
            target = self.mapped[a - 0x0F00]
            if 0x0F00 <= target < 0x0F10 + self.MAP_SLOTS:
                return 0
            value = self._reg(target)
            return 0 if value is None else value
        if a == 0x1801:
            return 0
        return None

    def read_registers(self, address, count):
        with self.plant.lock:
            out = []
            for a in range(address, address + count):
                v = self._reg(a)
                if v is None:
                    return ILLEGAL_ADDRESS
                out.append(v & 0xFFFF)
            return out

    def write_registers(self, address, values, single):
        with self.plant.lock:
            for a in range(address, address + len(values)):
                if self._reg(a) is None or 0x0F00 <= a < 0x0F00 + self.MAP_SLOTS or a == 0x1003 \
                        or a in (0x602A, 0x602B):
                    return ILLEGAL_ADDRESS
            trigger = None
            for a, v in zip(range(address, address + len(values)), values):
                if a in (0x0000, 0x0001, 0x000E):
                    self.params[a] = v
                elif a == 0x000F:
                    if v not in (0, 1):
                        return ILLEGAL_VALUE
                    self.params[a] = v
                    (self.axis.enable if v else self.axis.disable)()
                elif 0x6200 <= a <= 0x6206:
                    self.pr0[a - 0x6200] = v
                elif a in (0x6207, 0x6002):
                    trigger = v
                elif 0x0F10 <= a < 0x0F10 + self.MAP_SLOTS:
                    if self._reg(v) is None or 0x0F00 <= v < 0x0F10 + self.MAP_SLOTS:
                        return ILLEGAL_VALUE    # only existing parameters can be mapped
                    self.mapped[a - 0x0F10] = v
                elif a == 0x1801:
                    if v == 0x1111:
                        self.axis.clear_fault()
                    elif v not in (0x2211, 0x2244):
                        return ILLEGAL_VALUE
            if trigger is not None:
                return self._trigger(trigger)
            return None

    def _trigger(self, code: int):
        ax = self.axis
        if code == 0x40:
            ax.stop()
        elif code == 0x20:
            ax.home()
        elif code & 0xFFF0 == 0x10:
            path = code & 0x0F
            if path != 0:
                return ILLEGAL_VALUE       # only PR0 is emulated
            self.last_path = path
            mode = self.pr0[0]
            target = _join32(self.pr0[1], self.pr0[2])
            rpm, ppr = self.pr0[3], _join32(self.params[0x0000], self.params[0x0001])
            if ppr < 1:
                return ILLEGAL_VALUE      # no resolution to run the path at
            # Pr9.03 rpm at Pr0.00 pulses/rev; 0 rpm (the manual's own PR0 example frame, which
            # the drive answers normally): the plant's top speed (MODBUS.md, leniencies)
            speed = rpm_speed(ax, rpm, ppr) if rpm else ax.config.max_speed
            if mode & 0x000F == 0x01:     # position mode: 0x01 absolute, 0x41 relative (bit 6)
                if mode & 0x40:
                    target += ax.position
                ax.move_to(target, speed)
            else:
                return ILLEGAL_VALUE
        else:
            return ILLEGAL_VALUE
        return None


class ArcusTitan(DeviceModel):
    """Arcus TITAN drive-controller (TITAN-SVX Software Manual Rev 4.01 §4, Table A.0; coil map
    of the TITAN-IMX over Modbus TCP).

    FC03/FC16 only on register pairs starting at an even address (Table 4.2), 32-bit values
    BYTE4..BYTE1 i.e. high word first (§4.3). Pair 0: write = absolute target, read = actual
    position; pairs 2/4/6/8/10(write)/14: target velocity (rpm, of a motor of the plant's
    steps per revolution), accel, jerk, move profile, homing mode, set position: a target move
    runs at pair 2's velocity; pair 10 (read): MST status, bit 0 enabled, 1 in position, 2 moving, 3 in fault,
    4 homed. Coils act on a rising edge (write false, then true): 7 servo on, 8 servo off,
    9 start target move, 12 home, 13 clear fault, 14 stop; coils 0-6 are outputs / LEDs;
    coil 104 servo on as in the SVX manual's §4.2 example 2 (``01 05 00 68 FF 00 0D E6``).
    Function codes FC03, FC05, FC16 only (Table 4.1): FC06 and FC01 (reading coils) are illegal
    functions, and so is FC15, although the public TITAN-IMX integration writes its coils with
    FC15 (``write_coils``): the manual's table is what is emulated.
    """

    model = "arcus-titan"
    profile = "arcus_titan"
    function_codes = frozenset({0x03, 0x05, 0x10})     # SVX manual Table 4.1
    is_drive = True
    N_COILS = 15

    def __init__(self, plant, roles, unit):
        super().__init__(plant, roles, unit)
        self.pairs = {0: 0, 2: 10000, 4: 100000, 6: 10000, 8: 1, 10: 2, 12: 0, 14: 0}
        self.coils = {a: False for a in (*range(self.N_COILS), 104)}

    def _pair_ok(self, address, count):
        if address % 2 or address not in self.pairs:
            return ILLEGAL_ADDRESS
        if count != 2:
            return ILLEGAL_VALUE
        return None

    def read_registers(self, address, count):
        with self.plant.lock:
            bad = self._pair_ok(address, count)
            if bad:
                return bad
            ax = self.axis
            if address == 0:
                value = ax.position
            elif address == 10:
                moving = ax.moving
                value = ((1 if ax.enabled else 0) | (0 if moving else 2) | (4 if moving else 0)
                         | (8 if ax.fault is not None else 0) | (16 if ax.homed else 0))
            else:
                value = self.pairs[address]
            return list(_split32(value))

    def write_registers(self, address, values, single):
        if single:
            return ILLEGAL_FUNCTION
        with self.plant.lock:
            bad = self._pair_ok(address, len(values))
            if bad:
                return bad
            self.pairs[address] = _join32(values[0], values[1])
            return None

    def write_coil(self, address, value):
        if address not in self.coils:
            return ILLEGAL_ADDRESS
        with self.plant.lock:
            rising = value and not self.coils[address]
            self.coils[address] = bool(value)
            if not rising:
                return None
            ax = self.axis
            action = {7: ax.enable, 104: ax.enable, 8: ax.disable, 12: ax.home, 13: ax.clear_fault,
                      14: ax.stop}.get(address)
            if address == 9:              # at the target velocity of pair 2 (rpm)
                rpm = self.pairs[2]
                if rpm < 1:
                    return ILLEGAL_VALUE
                ax.move_to(self.pairs[0], rpm_speed(ax, rpm, ax.config.steps_per_rev))
            elif action is not None:
                action()
            return None


class BriterMultiturn(DeviceModel):
    """BRITER RS485 Modbus multi-turn absolute encoder (user manual §1.2, §1.3.1).

    FC03 and FC06. 0x0000/0x0001 encoder value, 32-bit, high word first, modulo 2^32;
    0x0002 turns; 0x0003 single-turn value scaled to 16 bits; 0x0004 device address;
    0x0005 baud code (4 = 115200); 0x0008 zero mark (write 1: current value becomes 0);
    0x0009 direction (0 clockwise = the plant's positive sense, 1 reversed).
    """

    model = "briter-multiturn"
    profile = "briter_multiturn"
    function_codes = frozenset({0x03, 0x06})           # manual §1.2
    VALID = range(0x0000, 0x000A)

    def __init__(self, plant, roles, unit):
        super().__init__(plant, roles, unit)
        self.zero = 0
        self.direction = 0
        self.baud = 4

    def _value(self) -> int:
        counts = self.axis.encoder_counts() - self.zero
        return -counts if self.direction else counts

    def read_registers(self, address, count):
        if address not in self.VALID or address + count - 1 not in self.VALID:
            return ILLEGAL_ADDRESS
        with self.plant.lock:
            value = self._value()
            cpr = self.axis.config.encoder_counts_per_rev
            hi, lo = _split32(value)
            regs = [hi, lo, (value // cpr) & 0xFFFF, ((value % cpr) * 65536 // cpr) & 0xFFFF,
                    self.unit, self.baud, 0, 0, 0, self.direction]
            return regs[address:address + count]

    def write_registers(self, address, values, single):
        if not single:
            return ILLEGAL_FUNCTION
        v = values[0]
        with self.plant.lock:
            if address == 0x0008:
                if v != 1:
                    return ILLEGAL_VALUE
                self.zero = self.axis.encoder_counts()
                return None
            if address == 0x0009:
                if v not in (0, 1):
                    return ILLEGAL_VALUE
                self.direction = v
                return None
            if address == 0x0005:
                if v not in range(5):
                    return ILLEGAL_VALUE
                self.baud = v
                return None
            return ILLEGAL_ADDRESS


class DualEncoderInterface(DeviceModel):
    """Two-channel absolute encoder interface (the lab's own document,
    drivers/profiles/dual_encoder_interface.toml header): channel c's signed 32-bit count at
    holding registers 2c (high word) and 2c+1; FC03 only. Roles: (channel 0, channel 1)."""

    model = "dual-encoder"
    profile = "dual_encoder_interface"
    function_codes = frozenset({0x03})
    roles_needed = 2

    def read_registers(self, address, count):
        if address < 0 or address + count > 4:
            return ILLEGAL_ADDRESS
        with self.plant.lock:
            regs = []
            for role in self.roles:
                regs += _split32(self.plant.axes[role].encoder_counts())
            return regs[address:address + count]


MODELS = {m.model: m for m in (LeadshineCS2RS, ArcusTitan, BriterMultiturn, DualEncoderInterface)}
# shipped driver profile name -> the model emulating the same document (names only)
PROFILE_MODELS = {m.profile: m.model for m in MODELS.values()}
