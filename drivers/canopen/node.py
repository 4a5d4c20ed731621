"""What every CANopen node driver shares (CiA 301): the node on its bus's link, SDO with typed
errors and retries, NMT, the TPDO1 mapping the batched reads use, EMCY."""
from __future__ import annotations

import logging
import pathlib
import struct
import threading

import can
import canopen
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from drivers.link import SAFE, attempt
from timebase.clock import REAL_CLOCK
from drivers.params import CanopenParams, params_of
from drivers.canopen.link import CanLink
from drivers.errors import (ConfigurationError, DeviceDisconnected, DeviceFault, DeviceTimeout,
                            ProtocolError)
from timebase.wire import can_frame_s

log = logging.getLogger(__name__)

ABORT_TEXT = SdoAbortedError.CODES

# The shipped EDS files: one copy in devicedata/eds, beside this package in the source tree
# (an editable install) and in site-packages (a regular install: package data), read by path.
EDS_DIR = pathlib.Path(__file__).resolve().parents[2] / "devicedata" / "eds"
CIA402_EDS = EDS_DIR / "cia402_drive.eds"
CIA406_EDS = EDS_DIR / "cia406_encoder.eds"


class _CanopenNode:
    """What both drivers share: the node on the link, SDO with typed errors, TPDO1 setup."""

    PROFILE = 0
    DEFAULT_EDS = CIA402_EDS
    DRIVER = "cia406"       # the params model (drivers.params) of the driver

    def __init__(self, cfg: dict, *, name: str, clock=None):
        self.name = name
        self.clock = clock if clock is not None else REAL_CLOCK
        p = self.params = params_of(self.DRIVER, cfg, name, CanopenParams)   # types, bounds, defaults
        self._take_params(p)
        self.node_id = p.node_id
        self._sdo_timeout, self._pdo_timeout = p.sdo_timeout, p.pdo_timeout
        self._retries, self._feedback = p.retries, p.feedback
        eds = pathlib.Path(p.eds or self.DEFAULT_EDS)
        if not eds.is_file():
            raise ConfigurationError(name, f"EDS file {eds} not found", "eds")
        self._cob = 0x180 + self.node_id
        self.last_emcy: tuple[int, int] | None = None
        self._closed = False
        self._lock = threading.RLock()
        self.link = CanLink.shared(p, name, self.clock)
        try:
            self.link.start_trace(p.trace, name)
            try:
                self.node = canopen.RemoteNode(self.node_id, str(eds))
            except Exception as exc:  # configparser / value errors of a broken EDS
                raise ConfigurationError(name, f"cannot read EDS {eds}: {exc}", "eds") from None
            self.node.sdo.RESPONSE_TIMEOUT = self._sdo_timeout
            self.node.sdo.MAX_RETRIES = 1  # retries are ours, where they are safe
            if self.node_id in self.link.network:
                raise ConfigurationError(name, f"node {self.node_id} is already open on this bus", "node_id")
            self.link.network.add_node(self.node)
            self.node.emcy.add_callback(self._on_emcy)
            self._open()
        except BaseException:
            self._release()
            raise

    def _take_params(self, p: CanopenParams) -> None:
        """A profile's own params, taken before the node opens (subclasses)."""

    @classmethod
    def from_config(cls, cfg: dict, *, name: str, clock=None):
        """Open the device described by the rig table ``cfg`` (keys in the class docstring)."""
        return cls(cfg, name=name, clock=clock)

    # -- SDO with typed errors ------------------------------------------------------------------
    def _where(self, index: int, sub: int = 0) -> str:
        return f"node {self.node_id} 0x{index:04X}:{sub:02X}"

    def _check_open(self, where: str) -> None:
        if self._closed:
            raise DeviceDisconnected(self.name, "device is closed", where)

    def _sdo(self, fn, index: int, sub: int, *args):
        with self._lock:  # canopen's SDO client serves one exchange at a time
            return self._sdo_locked(fn, index, sub, *args)

    def _sdo_locked(self, fn, index: int, sub: int, *args):
        """One confirmed SDO exchange under the retry class ``safe`` (:func:`drivers.link.attempt`):
        an upload is a query, a download a level write of one object (a controlword written
        twice makes no second edge); an abort is the device's answer, never re-sent."""
        where = self._where(index, sub)
        self._check_open(where)
        tries = self._retries + 1
        last: list[Exception] = []

        def send():
            if last:
                self.link._count("sdo_retries")
            self.link.transactions += 1     # one SDO request (and its answer) per attempt
            try:
                return fn(index, sub, *args)
            except SdoAbortedError as exc:
                text = ABORT_TEXT.get(exc.code, "abort")
                raise DeviceFault(self.name, f"SDO abort 0x{exc.code:08X} ({text})", where) from None
            except (SdoCommunicationError, struct.error) as exc:  # struct: a short answer frame
                last.append(exc)
                # the text attempt() notes when it sends the request again
                raise ProtocolError(self.name, f"SDO retried after {exc}", where) from None
            except (can.CanError, OSError) as exc:
                raise DeviceDisconnected(self.name, f"CAN bus error: {exc}", where) from None
            except RuntimeError as exc:  # canopen: "Not connected to CAN bus"
                raise DeviceDisconnected(self.name, str(exc), where) from None
            except Exception:
                self.link.raise_if_dead(self.name, where)
                raise

        try:
            return attempt(send, SAFE, attempts=tries, owner=self.link, what="SDO",
                           ambiguous=(ProtocolError,))
        except ProtocolError:
            if not last:
                raise
        if "No SDO response" in str(last[-1]):
            raise DeviceTimeout(self.name, f"no SDO response in {self._sdo_timeout:g} s ({tries} tries)", where)
        raise ProtocolError(self.name, f"bad SDO response: {last[-1]} ({tries} tries)", where)

    def upload(self, index: int, sub: int = 0, fmt: str = "<I") -> int:
        """Read one object over SDO, decoded with struct format ``fmt``."""
        data = self._sdo(self.node.sdo.upload, index, sub)
        size = struct.calcsize(fmt)
        if len(data) < size:
            raise ProtocolError(self.name, f"{len(data)} bytes, expected {size}", self._where(index, sub))
        return struct.unpack(fmt, data[:size])[0]

    def upload_stamped(self, index: int, sub: int = 0, fmt: str = "<I") -> tuple[int, float]:
        """:meth:`upload`, and the rig-clock time the node read the object: the node answers
        an SDO upload with the value it has when it handles the request, so that is when the
        answer arrived less the answer frame's wire time (the expedited response, CiA 301
        §7.2.4.3.6: command byte, index, sub-index, 4 data bytes; timebase.wire)."""
        data = self._sdo(self.node.sdo.upload, index, sub)
        t = self.clock.now()
        size = struct.calcsize(fmt)
        if len(data) < size:
            raise ProtocolError(self.name, f"{len(data)} bytes, expected {size}", self._where(index, sub))
        if len(data) <= 4:
            answer = bytes((0x43 | (4 - len(data)) << 2, index & 0xFF, index >> 8, sub)) + data.ljust(4, b"\0")
            t -= can_frame_s(0x580 + self.node_id, answer, self.link.bitrate)
        return struct.unpack(fmt, data[:size])[0], t

    def download(self, index: int, sub: int, value: int, fmt: str = "<I") -> None:
        """Write one object over SDO (confirmed), encoded with struct format ``fmt``."""
        try:
            data = struct.pack(fmt, value)
        except struct.error:
            raise ConfigurationError(self.name, f"value {value} does not fit {fmt}", self._where(index, sub)) from None
        self._sdo(self.node.sdo.download, index, sub, data)

    # -- opening ----------------------------------------------------------------------------
    def _open(self) -> None:
        try:
            dtype = self.upload(0x1000, 0)
        except DeviceTimeout:
            # a node in NMT STOPPED answers no SDO: wake it to PRE-OPERATIONAL, ask once more
            self._nmt("PRE-OPERATIONAL")
            dtype = self.upload(0x1000, 0)
        if dtype & 0xFFFF != self.PROFILE:
            raise ConfigurationError(self.name, f"device type 0x{dtype:08X} is not a CiA {self.PROFILE} device",
                                     self._where(0x1000))
        self._nmt("PRE-OPERATIONAL")
        self._map_tpdo1()
        self._map_rpdo1()
        self._nmt("OPERATIONAL")
        self._configure()
        if self._feedback == "sync":
            self.link.sync([self._cob], self._pdo_timeout, self._retries)  # NMT and mapping took

    def _nmt(self, state: str) -> None:
        try:
            self.node.nmt.state = state
        except (can.CanError, RuntimeError, OSError) as exc:
            raise DeviceDisconnected(self.name, f"cannot send NMT {state}: {exc}", f"node {self.node_id} NMT") from None

    def _mapping(self) -> list[int]:
        raise NotImplementedError

    def _map_tpdo1(self) -> None:
        entries = self._mapping()
        self.download(0x1800, 1, self._cob | 0x80000000)   # invalid while remapping
        self.download(0x1800, 2, 1, "<B")                   # synchronous, every SYNC
        self.download(0x1A00, 0, 0, "<B")
        for k, entry in enumerate(entries, start=1):
            self.download(0x1A00, k, entry)
        self.download(0x1A00, 0, len(entries), "<B")
        self.download(0x1800, 1, self._cob)
        for n in range(1, 4):  # nothing else on our SYNCs
            try:
                cob = self.upload(0x1800 + n, 1)
                if not cob & 0x80000000:
                    self.download(0x1800 + n, 1, cob | 0x80000000)
            except DeviceFault:
                pass  # the device has fewer TPDOs
        length = sum(e & 0xFF for e in entries) // 8
        self.link.register_tpdo(self._cob, length, self.name, f"node {self.node_id} TPDO1 0x{self._cob:03X}")

    def _map_rpdo1(self) -> None:
        """Map RPDO1 where a profile sends cyclic commands over PDO (none by default)."""

    def _configure(self) -> None:
        pass

    def _on_emcy(self, err) -> None:
        try:
            self.link._count("emcy")
            self.last_emcy = (err.code, err.register) if err.code & 0xFF00 else None
        except Exception:  # noqa: BLE001
            log.exception("EMCY handler failed")

    def _release(self) -> None:
        try:
            self.link.unregister_tpdo(self._cob)
            if self.node_id in self.link.network.nodes and self.link.network.nodes[self.node_id] is getattr(self, "node", None):
                del self.link.network[self.node_id]
        finally:
            self.link.release()

    def close(self) -> None:
        if self._closed:
            return
        try:
            self._shutdown()
        finally:
            self._closed = True
            self._release()

    def _shutdown(self) -> None:
        pass
