"""The Zaber chain on a PTY: framing (addresses, message ids, checksums), the wire time each
line costs on the plant's clock, alert messages, and fault injection. The commands
themselves are :mod:`fakes.zaber.device`'s; the clause table is in :mod:`fakes.zaber`.
"""
from __future__ import annotations

import threading
import time

from fakes.faults import FaultInjector
from fakes.pty import PtyPort
from fakes.zaber.device import (ACCEL_DATA_PER_USTEP_S2, PRODUCTS, VELOCITY_DATA_PER_USTEP_S,
                                AxisState, Device, DeviceModel, Reject)
from timebase.wire import serial_s

FAULT_KINDS = ("latency", "no_answer", "garble", "bad_crc", "exception", "disconnect", "stall")
# The link defaults of the zaber-ascii driver's params (drivers/params.py ZaberParams: baudrate
# 115200; a link's latency_s, timebase/wire.py: 0 unless measured). Duplicated, not imported:
# the fakes never import drivers.
DEFAULT_BAUDRATE = 115200
DEFAULT_LATENCY_S = 0.0
ALERT_POLL_S = 0.002            # how often (real time) a pending alert's motion is looked at


def lrc(body: bytes) -> int:
    """Zaber ASCII checksum: two's complement of the 8-bit sum of ``body``."""
    return (-sum(body)) & 0xFF


class ZaberEmulator(PtyPort):
    """Zaber ASCII devices on one PTY. ``devices`` maps a device address to the plant
    axis roles of its axes 1..N, e.g. ``{1: ("ns", "ew")}`` (one two-axis controller,
    the default) or ``{1: ("ns",), 2: ("ew",)}`` (two daisy-chained single-axis drives).

    ``baudrate`` and ``latency_s`` are the link's: every line received and every reply or
    alert sent costs ``timebase.wire.serial_s(len(bytes), baudrate)`` on the plant's clock,
    and each answered request ``latency_s`` once more. ``transcript`` (a list, if given)
    receives ``("rx" | "tx", bytes)`` for every line, in order.
    """

    name = "zaber"

    def __init__(self, plant, devices: dict[int, tuple[str, ...]] | None = None,
                 faults: dict[int, FaultInjector] | None = None, seed: int = 0, *,
                 baudrate: float = DEFAULT_BAUDRATE, latency_s: float = DEFAULT_LATENCY_S,
                 transcript: list | None = None):
        devices = devices or {1: ("ns", "ew")}
        faults = faults or {}
        for number, roles in devices.items():     # validate before opening the PTY
            if not 1 <= number <= 99:
                raise ValueError(f"zaber fake: device address must be 1..99, got {number}")
            if len(roles) not in PRODUCTS:
                raise ValueError(f"zaber fake: device {number} needs "
                                 f"{' or '.join(map(str, PRODUCTS))} axes (an emulated "
                                 f"{'/'.join(p[0] for p in PRODUCTS.values())}), got {len(roles)}")
            for role in roles:
                if role not in plant.axes:
                    raise ValueError(f"zaber fake: no plant axis {role!r} (have {', '.join(plant.axes)})")
        if not (baudrate > 0 and baudrate < float("inf")):
            raise ValueError(f"zaber fake: baudrate must be > 0, got {baudrate!r}")
        if not (latency_s >= 0 and latency_s < float("inf")):
            raise ValueError(f"zaber fake: latency_s must be >= 0 s, got {latency_s!r}")
        super().__init__()
        self.plant = plant
        self.model = DeviceModel(plant)
        self.baudrate, self.latency_s = float(baudrate), float(latency_s)
        self.transcript = transcript
        self.devices: dict[int, Device] = {}
        for number, roles in sorted(devices.items()):
            axes = []
            for role in roles:
                cfg = plant.axes[role].config
                axes.append(AxisState(role, round(cfg.max_speed * VELOCITY_DATA_PER_USTEP_S),
                                      max(1, round(cfg.accel * ACCEL_DATA_PER_USTEP_S2))))
            inj = faults.get(number) or FaultInjector(device=f"zaber-{number}", seed=seed + number)
            self.devices[number] = Device(number, axes, inj)
        self.requests = 0
        self._io = threading.RLock()          # one line in or out at a time: replies, alerts
        self._alert_wake = threading.Event()
        self._alert_thread: threading.Thread | None = None

    @property
    def faults(self) -> dict[int, FaultInjector]:
        """The fault injector of each emulated device, by address."""
        return {n: d.faults for n, d in self.devices.items()}

    # -- the wire ----------------------------------------------------------------------
    def _charge(self, nbytes: int, extra_s: float = 0.0) -> None:
        """``nbytes`` of 8N1 serial (and ``extra_s``) on the plant's clock."""
        self.plant.clock.sleep(serial_s(nbytes, self.baudrate) + extra_s)

    def _transmit(self, message: bytes, first_of_transaction: bool) -> None:
        self._charge(len(message), self.latency_s if first_of_transaction else 0.0)
        if self.transcript is not None:
            self.transcript.append(("tx", message))
        self.send(message)

    # -- alerts ------------------------------------------------------------------------
    def start(self):
        super().start()
        self._alert_thread = threading.Thread(target=self._watch_alerts, daemon=True,
                                              name=f"{self.name}-alerts")
        self._alert_thread.start()
        return self

    def _alerts_due(self) -> bool:
        return any(d.alerts and any(st.alert_due for st in d.axes) for d in self.devices.values())

    def _watch_alerts(self) -> None:
        while not self._stopping and not self.disconnected:
            if not self._alerts_due():
                self._alert_wake.wait()
                self._alert_wake.clear()
                continue
            self.send_alerts()
            time.sleep(ALERT_POLL_S)

    def send_alerts(self) -> None:
        """``!dd a IDLE FLAG`` for each axis whose motion has ended since it started, on a
        device with ``comm.alert`` 1 (sent before the reply to any later request)."""
        with self._io:
            for dev in self.devices.values():
                if not dev.alerts:
                    continue
                for a, st in enumerate(dev.axes, start=1):
                    if not st.alert_due:
                        continue
                    with self.plant.lock:
                        if self.plant.axes[st.role].moving:
                            continue
                        st.alert_due = False
                        flag = self.model.top_flag([st])
                    body = f"{dev.number:02d} {a} IDLE {flag}".encode("ascii")
                    if dev.checksum_replies:
                        body += b":%02X" % lrc(body)
                    self._transmit(b"!" + body + b"\r\n", False)

    def close(self) -> None:
        self._stopping = True
        self._alert_wake.set()
        if self._alert_thread is not None and self._alert_thread is not threading.current_thread():
            self._alert_thread.join(timeout=5.0)
        self._alert_thread = None
        super().close()

    # -- framing -----------------------------------------------------------------------
    def handle_line(self, line: bytes) -> None:
        with self._io:
            if self.transcript is not None:
                self.transcript.append(("rx", line))
            self._charge(len(line) + 1)     # the line and its terminator, before acting on it
            self.send_alerts()              # motions that ended before this line arrived
            self._handle(line)
            if self._alerts_due():
                self._alert_wake.set()

    @staticmethod
    def command_text(line: bytes) -> bytes | None:
        """The command in ``line`` (after its ``/``), as the device's receiver assembles it:
        bytes before the first ``/`` are not a command; a later ``/`` is a character of the
        command; backspace erases the last byte, DEL and any byte outside 32..126 discard
        the command received so far (clause F2). None when no command remains."""
        cmd: bytearray | None = None
        for b in line:
            if b == 0x2F and cmd is None:
                cmd = bytearray()
            elif cmd is None:
                continue
            elif b == 0x08:
                if cmd:
                    cmd.pop()
            elif 32 <= b <= 126:
                cmd.append(b)
            else:                       # DEL or an unsupported character
                cmd = None
        return None if cmd is None else bytes(cmd)

    def _handle(self, line: bytes) -> None:
        body = self.command_text(line)
        if body is None:
            return                      # not a command: devices ignore it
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
        tokens = body.decode("ascii").split(" ")
        tokens = [t for t in tokens if t]
        nums: list[int] = []
        while tokens and len(nums) < 3 and tokens[0].isdigit():
            nums.append(int(tokens.pop(0)))
        address = nums[0] if nums else 0
        axis = nums[1] if len(nums) > 1 else 0
        msg_id = nums[2] if len(nums) > 2 else None
        targets = [d for n, d in self.devices.items() if address in (0, n)]
        first = True
        for dev in targets:
            self.requests += 1
            if self._answer(dev, axis, msg_id, tokens, checksum, msg_id is not None and msg_id > 99,
                            first):
                first = False
            if self.disconnected:
                return

    def _answer(self, dev: Device, axis: int, msg_id, tokens, checksum: bool, bad_id: bool,
                first: bool) -> bool:
        """Act on the request and send its reply; True if a reply was sent."""
        decision = dev.faults.decide(FAULT_KINDS)
        if decision.unanswered(self.disconnect):
            return False
        ok, data = True, "0"
        if "exception" in decision:
            ok, data = False, "AGAIN"
        else:
            try:
                if bad_id:
                    raise Reject("BADMESSAGEID")
                data = self.model.execute(dev, axis, tokens)
            except Reject as rej:
                ok, data = False, rej.reason
        scope = self.model.scope(dev, axis)
        if "stall" in decision:
            with self.plant.lock:
                for st in scope:
                    self.plant.axes[st.role].inject_stall()
        if "latency" in decision:
            time.sleep(decision.latency_s)   # real time: the driver's timeout is under test
        with self.plant.lock:
            busy = self.model.busy(scope)
            flag = self.model.top_flag(scope)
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
        self._transmit(message + b"\r\n", first)
        return True
