"""CiA 301, what every slave of the simulated rig does: SDO server with fault injection, NMT
slave, SYNC consumer sending the mapped TPDOs, RPDOs, EMCY producer (see :mod:`fakes.canopen`)."""
from __future__ import annotations

import logging
import pathlib
import struct
import threading
from typing import TYPE_CHECKING, Callable, cast

import canopen
from canopen.sdo import SdoAbortedError

from timebase.clock import RealClock
from fakes.canopen.sdo import StrictLocalNode
from fakes.faults import FaultInjector

if TYPE_CHECKING:
    from fakes.canopen.bus import Producer

log = logging.getLogger("fakes.canopen")

# The EDS files, one copy shared with the drivers (devicedata/eds: package data beside this
# package, in the source tree and in site-packages alike), read by path: fakes import no driver.
EDS_DIR = pathlib.Path(__file__).resolve().parents[2] / "devicedata" / "eds"
DRIVE_EDS = EDS_DIR / "cia402_drive.eds"
ENCODER_EDS = EDS_DIR / "cia406_encoder.eds"

SDO_FAULTS = ("latency", "no_answer", "drop", "garble", "emcy", "disconnect", "stall")
SYNC_FAULTS = SDO_FAULTS
UNUSED_COB_ID = 0x7F0  # no CiA 301 service uses it: the "unexpected identifier" of garble

# CiA 301 abort codes used here
ABORT_RANGE = 0x06090030
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_STATE = 0x08000022
ABORT_UNSUPPORTED = 0x06010000   # unsupported access to an object
EMCY_SYNC_LENGTH = 0x8240  # CiA 301 EMCY: unexpected SYNC data length
MAX_CATCH_UP = 1000        # produced frames one look of the producer may send per timer


def _u(fmt: str, data: bytes) -> int:
    return struct.unpack(fmt, bytes(data))[0]


def _restricted(can_id: int) -> bool:
    """CiA 301 §7.3.5: CAN-IDs no PDO may use (NMT, SYNC/EMCY, TIME, SDO, NMT error control, LSS)."""
    return (can_id <= 0x7F or 0x101 <= can_id <= 0x180 or 0x581 <= can_id <= 0x5FF
            or 0x601 <= can_id <= 0x67F or 0x6E0 <= can_id <= 0x6FF or can_id >= 0x701)


class _TxGate:
    """Stands in for the network on the SDO server's send path, to drop or garble answers."""

    def __init__(self, network: canopen.Network):
        self.network = network
        self.drop = False
        self.garble = False

    def send_message(self, can_id: int, data, remote: bool = False) -> None:
        if self.drop:
            self.drop = False
            return
        data = bytearray(data)
        if self.garble:
            self.garble = False
            data[0] = 0xE0 | (data[0] & 0x1F)  # command specifier 7: no such SDO response
        self.network.send_message(can_id, data, remote)

    def __getattr__(self, name):
        return getattr(self.network, name)


class _Slave:
    """What CiA 301 asks of every node: SDO with faults, NMT, SYNC → TPDOs, RPDOs, EMCY."""

    kind = "node"

    def __init__(self, network: canopen.Network, node_id: int, eds, plant, role: str,
                 faults: FaultInjector | None):
        self.network = network
        self.node_id = node_id
        self.plant = plant
        self.role = role
        self.axis = plant.axes[role]
        self.clock = getattr(network, "clock", plant.clock)  # the rig's (WireNetwork's)
        self.faults = faults if faults is not None else FaultInjector(device=f"{self.kind} {node_id}")
        self.lock = threading.RLock()
        self.producer: Producer | None = None  # the rig's (heartbeats, event timers)
        self._hb_period = 0.0             # s; 0: no heartbeat (0x1017)
        self._hb_next: float | None = None
        self._evt: dict[int, list[float]] = {}   # TPDO n -> [period s, next due]
        # when the TPDO configuration or the NMT state last changed (event timers restart)
        self._timers_dirty: float | None = self.clock.now()
        self._sync_length_error = False
        self.node = StrictLocalNode(node_id, str(eds), self._heartbeat_changed)
        self.disconnected = False
        self.sync_count = 0
        self.sync_sampled_t: float | None = None   # clock time the last SYNC's TPDOs were sampled
        self._latched: list[tuple[int, bytes]] | None = None   # those TPDOs, to be sent
        self._sync_latched = False        # the rig latched this SYNC already (latch_sync)
        self.emcy_sent: list[int] = []
        self._wall = RealClock()
        self._pending_rpdo: dict[int, bytes] = {}
        self._tpdo_cache: dict[int, tuple | None] = {}
        self.node.add_read_callback(self._guard(self._on_read, None))
        self.node.add_write_callback(self._guard(self._on_write, "raise"))
        network.add_node(self.node)
        # route the node's own SDO server through the fault gate
        network.unsubscribe(self.node.sdo.rx_cobid, self.node.sdo.on_request)
        self._gate = _TxGate(network)
        # the gate stands in for the Network (send_message its own, the rest forwarded)
        self.node.sdo.network = cast(canopen.Network, self._gate)
        network.subscribe(self.node.sdo.rx_cobid, self._guard(self._on_sdo, None))
        network.subscribe(0, self._guard(self._on_nmt, None))
        network.subscribe(0x80, self._guard(self._on_sync, None))
        for n in range(4):
            network.subscribe(0x200 + 0x100 * n + node_id, self._guard(self._on_rpdo, None))

    # -- plumbing -------------------------------------------------------------------------
    def _guard(self, fn: Callable, on_error):
        """Wrap a bus callback: a raising listener must never kill the Notifier thread."""
        def wrapped(*args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except SdoAbortedError:
                if on_error == "raise":
                    raise
            except Exception:  # noqa: BLE001 - logged, the bus keeps running
                log.exception("%s %d: callback failed", self.kind, self.node_id)
                if on_error == "raise":
                    raise SdoAbortedError(0x08000000) from None
            return None
        return wrapped

    def boot(self) -> None:
        """Power-on: boot-up message, then PRE-OPERATIONAL (CiA 301 NMT)."""
        self.node.nmt.send_command(0x81)  # initialisation: sends the boot-up frame
        self.node.nmt.send_command(0x80)  # pre-operational

    def close(self) -> None:
        self.producer = None

    # -- produced on the rig's clock: heartbeat (0x1017), event-timer TPDOs (0x18xx sub 5) --
    def _poke(self) -> None:
        if self.producer is not None:
            self.producer.poke()

    def _heartbeat_changed(self, period_ms: int) -> None:
        """The NMT slave's heartbeat start/stop (boot-up, a write of 0x1017): the next one is
        one period on (CiA 301 §7.2.8.3.2.2: the boot-up message counts as the first)."""
        with self.lock:
            self._hb_period = period_ms / 1000.0
            self._hb_next = self.clock.now() + self._hb_period if period_ms else None
        self._poke()

    def produce(self, now: float) -> float | None:
        """Send every heartbeat and event-timer TPDO due by ``now``; the next due time."""
        with self.lock:
            if self.disconnected:
                return None
            due = []
            if self._hb_period and self._hb_next is not None:
                self._hb_next = self._catch_up(self._hb_next, self._hb_period, now, self._heartbeat)
                due.append(self._hb_next)
            if self._timers_dirty is not None:
                self._schedule_event_timers(self._timers_dirty)
            if self.nmt_state == "OPERATIONAL":
                for n, slot in self._evt.items():
                    slot[1] = self._catch_up(slot[1], slot[0], now, lambda n=n: self._transmit_tpdo(n))
                    due.append(slot[1])
            return min(due) if due else None

    @staticmethod
    def _catch_up(nxt: float, period: float, now: float, send) -> float:
        k = 0
        while nxt <= now and k < MAX_CATCH_UP:
            send()
            nxt += period
            k += 1
        return nxt if nxt > now else now + period

    def _heartbeat(self) -> None:
        self.network.send_message(0x700 + self.node_id, bytes([self.node.nmt._state]))

    def _schedule_event_timers(self, since: float) -> None:
        """Event timers of the valid TPDOs of transmission type 254/255 (CiA 301 §7.5.2.35:
        the event timer applies to event-driven TPDOs), restarted now; the inhibit time
        (sub 3, 100 µs) is the least interval between two."""
        self._evt = {}
        self._timers_dirty = None
        for n in range(4):
            if (0x1800 + n) not in self.node.object_dictionary:
                continue
            cfg = self._tpdo_config(n)
            if cfg is None or cfg[1] < 254 or not cfg[2]:
                continue
            event_ms = self.get_int(0x1800 + n, 5)
            if event_ms:
                period = max(event_ms / 1000.0, self.get_int(0x1800 + n, 3) * 1e-4)
                self._evt[n] = [period, since + period]

    @property
    def nmt_state(self) -> str:
        return self.node.nmt.state

    def get(self, index: int, subindex: int = 0) -> bytes:
        return self.node.get_data(index, subindex)

    def get_int(self, index: int, subindex: int = 0) -> int:
        obj = self.node._find_object(index, subindex)
        return obj.decode_raw(self.node.get_data(index, subindex))

    def store(self, index: int, subindex: int, value: int) -> None:
        """Set an object's value from the device side (no write callbacks)."""
        obj = self.node._find_object(index, subindex)
        self.node.data_store.setdefault(index, {})[subindex] = obj.encode_raw(value)
        self._tpdo_cache.clear()

    def emcy(self, code: int, register: int | None = None) -> None:
        """Send an EMCY frame (CiA 301: code, error register, 5 manufacturer bytes)."""
        reg = register if register is not None else self.get_int(0x1001)
        self.node.emcy.send(code, reg, b"\0" * 5)
        self.emcy_sent.append(code)

    # -- SDO with fault injection -----------------------------------------------------------
    def _on_sdo(self, can_id, data, timestamp):
        with self.lock:
            if self.disconnected or self.nmt_state == "STOPPED":
                return
            if data and data[0] & 0xE0 == 0x80:  # a client's abort: no answer, no transaction
                self.node.sdo.on_request(can_id, data, timestamp)
                return
            d = self.faults.decide(SDO_FAULTS)
            if self._apply_common(d):
                return
            if "no_answer" in d:
                return
            if "latency" in d:
                self._wall.sleep(d.latency_s)
            self._gate.drop = "drop" in d
            self._gate.garble = "garble" in d
            self.refresh()
            self.node.sdo.on_request(can_id, data, timestamp)
            self._gate.drop = self._gate.garble = False
        if self._timers_dirty is not None:
            self._poke()

    def _apply_common(self, d) -> bool:
        """Faults shared by SDO and SYNC; True when the node has just fallen silent."""
        if "disconnect" in d:
            self.disconnected = True
            return True
        if "stall" in d:
            self.inject_stall()
        if "emcy" in d:
            self.raise_emcy(d.emcy_code)
        return False

    def inject_stall(self) -> None:
        self.axis.inject_stall()

    def reconnect(self) -> None:
        """Undo an injected disconnect: the node answers again."""
        with self.lock:
            self.disconnected = False

    def raise_emcy(self, code: int) -> None:
        self.emcy(code)

    # -- NMT ------------------------------------------------------------------------------
    def _on_nmt(self, can_id, data, timestamp):
        # runs after the NmtSlave's own handler has changed its state
        if self.disconnected or len(data) < 2:
            return
        cmd, target = data[0], data[1]
        if target not in (0, self.node_id):
            return
        if cmd in (0x81, 0x82):  # reset node / reset communication
            with self.lock:
                self.reset(application=cmd == 0x81)
            self.boot()
        with self.lock:
            self._timers_dirty = self.clock.now()  # event timers restart on entering OPERATIONAL
        self._poke()

    def reset(self, application: bool) -> None:
        """NMT reset: communication objects (and with ``application`` all) back to defaults."""
        for index in list(self.node.data_store):
            if application or 0x1000 <= index < 0x2000:
                del self.node.data_store[index]
        self._pending_rpdo.clear()
        self._tpdo_cache.clear()
        self._timers_dirty = self.clock.now()
        self._sync_length_error = False

    # -- SYNC → TPDOs ----------------------------------------------------------------------
    def _on_sync(self, can_id, data, timestamp):
        """A SYNC: send the synchronous TPDOs sampled at its receipt (:meth:`latch_sync`; the
        rig latches every node before any sends, so all sample at the same instant)."""
        with self.lock:
            if not self._sync_latched:      # a node on a network without the rig's latch
                self.latch_sync(data)
            self._sync_latched = False
            frames, self._latched = self._latched, None
            for cob, payload in frames or ():
                self.network.send_message(cob, payload)

    def latch_sync(self, data) -> None:
        """What a SYNC does at the instant it is received, before any node answers it: the
        buffered RPDOs applied, the fault decided, and the data of the synchronous TPDOs
        sampled (CiA 301 §7.2.2.2: synchronous TPDOs carry what was sampled at the SYNC, so
        every node on one SYNC samples at the same time; ``sync_sampled_t``); :meth:`_on_sync`
        sends them. The rig calls it for every node first (:class:`fakes.canopen.CanopenRig`)."""
        with self.lock:
            self._sync_latched = True
            self._latched = None
            if self.disconnected or self.nmt_state not in ("PRE-OPERATIONAL", "OPERATIONAL"):
                return
            if len(data) != 0:
                # no 0x1019 in the EDS: a SYNC has no counter byte (CiA 301 §7.5.2.22); one
                # with data is no SYNC (CANopenNode CO_SYNC.c: ignored, EMCY 8240h once)
                if not self._sync_length_error:
                    self._sync_length_error = True
                    self.emcy(EMCY_SYNC_LENGTH, self.get_int(0x1001) | 0x10)
                return
            if self.nmt_state != "OPERATIONAL":
                return
            self.sync_count += 1
            for cob_id, payload in list(self._pending_rpdo.items()):
                self._apply_rpdo(cob_id, payload)
            self._pending_rpdo.clear()
            d = self.faults.decide(SYNC_FAULTS)
            if self._apply_common(d):
                return
            if "latency" in d:
                self._wall.sleep(d.latency_s)
            self.refresh()
            self.sync_sampled_t = self.clock.now()
            frames: list[tuple[int, bytes]] = []
            for n in range(4):
                frames += self._sync_tpdo(n, d)
            self._latched = frames

    def _tpdo_config(self, n: int) -> tuple[int, int, list[tuple[int, int, int]]] | None:
        # cached: read from the dictionary again only after a write to 0x18xx/0x1Axx or a reset
        if n not in self._tpdo_cache:
            self._tpdo_cache[n] = self._read_tpdo_config(n)
        return self._tpdo_cache[n]

    def _read_tpdo_config(self, n: int):
        cob = self.get_int(0x1800 + n, 1)
        if cob & 0x80000000:
            return None
        ttype = self.get_int(0x1800 + n, 2)
        entries = []
        for k in range(1, self.get_int(0x1A00 + n, 0) + 1):
            e = self.get_int(0x1A00 + n, k)
            entries.append((e >> 16, (e >> 8) & 0xFF, e & 0xFF))
        return cob & 0x7FF, ttype, entries

    def _build_tpdo(self, n: int):
        """TPDO n+1 from the dictionary: the canopen TPDO object with its data, or None."""
        cfg = self._tpdo_config(n) if (0x1800 + n) in self.node.object_dictionary else None
        if cfg is None:
            return None
        cob, _, entries = cfg
        tpdo = self.node.tpdo[n + 1]
        tpdo.cob_id = cob
        payload = bytearray()
        for index, sub, bits in entries:
            payload += self.get(index, sub)[: bits // 8]
        tpdo.data = payload
        return tpdo

    def _transmit_tpdo(self, n: int) -> None:
        self.refresh()
        tpdo = self._build_tpdo(n)
        if tpdo is not None:
            tpdo.transmit()

    def _sync_tpdo(self, n: int, d) -> list[tuple[int, bytes]]:
        """The frames TPDO n+1 sends on this SYNC, (COB-ID, data) each, sampled now."""
        cfg = self._tpdo_config(n) if (0x1800 + n) in self.node.object_dictionary else None
        if cfg is None:
            return []
        cob, ttype, _ = cfg
        if not 1 <= ttype <= 240 or self.sync_count % ttype:
            return []
        tpdo = self._build_tpdo(n)
        payload = bytes(tpdo.data)
        if "drop" in d or "no_answer" in d:
            return []
        if "garble" in d:
            return [(UNUSED_COB_ID, self.faults.garble(payload.ljust(8, b"\0"))), (cob, payload[:-1])]
        return [(tpdo.cob_id, payload)]

    # -- RPDOs ----------------------------------------------------------------------------
    def _on_rpdo(self, can_id, data, timestamp):
        with self.lock:
            if self.disconnected or self.nmt_state != "OPERATIONAL":
                return
            for n in range(4):
                if (0x1400 + n) not in self.node.object_dictionary:
                    continue
                cob = self.get_int(0x1400 + n, 1)
                if cob & 0x80000000 or cob & 0x7FF != can_id:
                    continue
                if self.get_int(0x1400 + n, 2) >= 254:
                    self._apply_rpdo(can_id, bytes(data))
                else:
                    self._pending_rpdo[can_id] = bytes(data)

    def _apply_rpdo(self, can_id: int, data: bytes) -> None:
        for n in range(4):
            if (0x1400 + n) not in self.node.object_dictionary:
                continue
            if self.get_int(0x1400 + n, 1) & 0x7FF != can_id:
                continue
            offset = 0
            for k in range(1, self.get_int(0x1600 + n, 0) + 1):
                e = self.get_int(0x1600 + n, k)
                index, sub, nbytes = e >> 16, (e >> 8) & 0xFF, (e & 0xFF) // 8
                chunk = data[offset: offset + nbytes]
                offset += nbytes
                if len(chunk) == nbytes:
                    try:
                        self.node.set_data(index, sub, chunk)
                    except SdoAbortedError as exc:  # a PDO has nobody to abort to
                        log.info("%s %d: RPDO write 0x%04X refused (0x%08X)", self.kind,
                                 self.node_id, index, exc.code)
            return

    # -- object access hooks ----------------------------------------------------------------
    def _on_read(self, index, subindex, od):
        return None

    def _on_write(self, index, subindex, od, data):
        if 0x1A00 <= index <= 0x1A03 or 0x1600 <= index <= 0x1603:
            self._check_mapping(index, subindex, data)
        elif (0x1400 <= index <= 0x1403 or 0x1800 <= index <= 0x1803) and subindex in (1, 2):
            self._check_pdo_parameter(index, subindex, data)
        if 0x1800 <= index <= 0x1803 or 0x1A00 <= index <= 0x1A03:
            self._tpdo_cache.clear()  # stored only after this callback: re-read at the next SYNC
            self._timers_dirty = self.clock.now()

    def _check_pdo_parameter(self, index, subindex, data):
        """COB-ID and transmission type of a PDO (CiA 301 §7.5.2.35, CANopenNode CO_PDO.c):
        bits 11..29 zero; a valid PDO's CAN-ID changes only through invalid; a PDO is made
        valid only with a mapping and not on a restricted CAN-ID; types 241..253 refused
        (reserved, or RTR-only, which this device does not offer)."""
        if subindex == 2:
            if 241 <= _u("<B", data) <= 253:
                raise SdoAbortedError(ABORT_RANGE)
            return
        cob = _u("<I", data)
        valid, can_id = not cob & 0x80000000, cob & 0x7FF
        old = self.get_int(index, 1)
        if cob & 0x3FFFF800 or (valid and not old & 0x80000000 and can_id != old & 0x7FF):
            raise SdoAbortedError(ABORT_RANGE)
        if valid and (_restricted(can_id) or self.get_int(index + 0x200, 0) == 0):
            raise SdoAbortedError(ABORT_RANGE)

    def _check_mapping(self, index, subindex, data):
        value = _u("<I", data) if len(data) == 4 else _u("<B", data)
        # the PDO must be invalid (COB-ID bit 31) and, for an entry, its count 0 (CiA 301
        # §7.5.2.36 mapping procedure; CANopenNode CO_PDO.c: ODR_UNSUPP_ACCESS)
        if not self.get_int(index - 0x200, 1) & 0x80000000:
            raise SdoAbortedError(ABORT_UNSUPPORTED)
        if subindex > 0 and self.get_int(index, 0) != 0:
            raise SdoAbortedError(ABORT_UNSUPPORTED)
        if subindex == 0:
            if value > 8:
                raise SdoAbortedError(ABORT_RANGE)
            bits = 0
            for k in range(1, value + 1):
                bits += self.get_int(index, k) & 0xFF
            if bits > 64:
                raise SdoAbortedError(ABORT_PDO_LENGTH)
            return
        if value == 0:
            return
        obj_index, obj_sub, bits = value >> 16, (value >> 8) & 0xFF, value & 0xFF
        try:
            obj = self.node._find_object(obj_index, obj_sub)
        except SdoAbortedError:
            raise SdoAbortedError(ABORT_NOT_MAPPABLE) from None
        if not obj.pdo_mappable or bits != len(obj):
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)

    def refresh(self) -> None:
        """Bring device state up to date with the plant (called before every answer)."""
