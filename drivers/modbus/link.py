"""One Modbus link per transport: a pymodbus SYNC client for a TCP host:port or a serial
port (RTU framing), shared by every device on it, addressed by unit id.

The link owns timeouts, retries and the mapping of pymodbus failures to typed errors:
an exception response is a :class:`DeviceFault` (with its code and the register), no
answer a :class:`DeviceTimeout`, bytes that never made a valid frame (bad CRC, garbled
header) a :class:`ProtocolError`, a closed socket or hung-up serial line a
:class:`DeviceDisconnected`. pymodbus's own retries are off (``retries=0``): this layer
decides what may be re-sent. Reads are idempotent and retried; writes are retried only
when their profile step says so (see :mod:`drivers.modbus.devices`).
"""
from __future__ import annotations

import logging
import select
import struct
import threading
from dataclasses import dataclass
from typing import Callable

import serial
from pymodbus.client import ModbusSerialClient, ModbusTcpClient
from pymodbus.constants import ExcCodes
from pymodbus.exceptions import ConnectionException, ModbusException, ModbusIOException
from pymodbus.framer import FramerType

from drivers.base import BatchedReads
from drivers.errors import (ConfigurationError, DeviceDisconnected, DeviceError, DeviceFault, DeviceTimeout,
                            PortUnavailable, ProtocolError)
from drivers.link import SAFE, Link, attempt
from drivers.modbus.plan import where_of
from drivers.params import modbus_latency_s
from timebase.wire import RTU_BITS_PER_BYTE, rtu_frame_s, rtu_gap_s

DEFAULT_BAUDRATE = 115200
DEFAULT_TIMEOUT = 0.3
DEFAULT_RETRIES = 2

# pymodbus logs every timeout with a frame dump; with no logging configured Python's
# last-resort handler would print it on stderr. The typed errors say it already; an
# application that configures logging still receives pymodbus's records.
logging.getLogger("pymodbus").addHandler(logging.NullHandler())

_EXC_NAMES = {int(c): c.name.lower().replace("_", " ") for c in ExcCodes}
_RESENT = (DeviceTimeout, ProtocolError, DeviceDisconnected)   # re-sent on a fresh attempt


@dataclass(frozen=True)
class LinkSettings:
    port: str
    baudrate: int = DEFAULT_BAUDRATE
    parity: str = "N"
    stopbits: int = 1
    timeout: float = DEFAULT_TIMEOUT
    retries: int = DEFAULT_RETRIES
    latency_s: float | None = None      # None: the transport's default (drivers.params)


def parse_tcp(port: str) -> tuple[str, int] | None:
    """(host, port) of a ``tcp://host:port`` address, or None for a serial port/PTY path."""
    if not port.startswith("tcp://"):
        return None
    rest = port[6:]
    host, sep, p = rest.rpartition(":")
    if not sep or not host or not p.isdigit() or not 0 < int(p) < 65536:
        raise ConfigurationError(port, "expected tcp://HOST:PORT", "port")
    return host, int(p)


class ModbusLink(Link, BatchedReads):
    """A pymodbus sync client behind a lock; devices on it are addressed by unit id. Shared,
    counted and traced as every :class:`~drivers.link.Link` (the trace hook sees each ADU
    pymodbus writes and the bytes it reads)."""

    def __init__(self, settings: LinkSettings, device: str | None = None, clock=None):
        tcp = parse_tcp(settings.port)
        Link.__init__(self, settings.port, clock, modbus_latency_s(settings.latency_s, tcp is not None))
        self.settings = settings
        self.port = settings.port
        self.lock = threading.RLock()
        self._rx = 0
        self._rx_prev = b""
        self._closed = False
        self._mapped: dict[int, tuple[int, ...]] = {}
        self._polls: dict[tuple, Callable[[], list]] = {}   # compiled polls: one result per device
        self.transport = "tcp" if tcp else "rtu"
        # wire time (timebase.wire): an RTU frame's bytes at 11 bits and the t3.5 before it;
        # on TCP the latency per transaction alone (Ethernet's own time is negligible)
        self._byte_s = 0.0 if tcp else RTU_BITS_PER_BYTE / settings.baudrate
        self._gap_s = 0.0 if tcp else rtu_gap_s(settings.baudrate)
        self.client: ModbusTcpClient | ModbusSerialClient
        if tcp:
            self.client = ModbusTcpClient(tcp[0], port=tcp[1], timeout=settings.timeout, retries=0,
                                          trace_packet=self._on_packet)
        else:
            self.client = ModbusSerialClient(settings.port, framer=FramerType.RTU,
                                             baudrate=settings.baudrate, parity=settings.parity,
                                             stopbits=settings.stopbits, timeout=settings.timeout,
                                             retries=0, trace_packet=self._on_packet)
        # open now, so that a port or server that is not there is said on opening, like on
        # every bus (pymodbus would otherwise connect on the first request)
        try:
            ok = self.client.connect()
        except (OSError, serial.SerialException, ModbusException) as exc:
            ok, why = False, str(exc)
        else:
            why = ("connection refused or host unreachable" if tcp else
                   "no such serial device, or it cannot be opened")
        if not ok:
            self.client.close()
            raise PortUnavailable(device or settings.port, f"cannot open {settings.port}: {why}",
                                  "port")

    # -- sharing -------------------------------------------------------------------------
    @classmethod
    def shared(cls, settings: LinkSettings, device: str | None = None, clock=None) -> "ModbusLink":
        """The link for ``settings.port`` (opened on first use), one more user; call
        ``release()`` when done. ``device`` names the rig's device in errors; ``clock`` (the
        rig's) times trace records."""
        def agree(link):
            if link.settings != settings:
                raise ConfigurationError(settings.port, f"port already open with {link.settings}, "
                                         f"not {settings}", "port")

        return super().shared_by_key(settings.port, lambda: cls(settings, device, clock), agree)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Close the pymodbus client (socket or serial port) and the trace file."""
        with self.lock:
            self._closed = True
            self.client.close()
            self._mapped.clear()
        self.stop_trace()

    def trace_writer(self, path: str, device: str):
        from drivers.trace import TraceWriter

        return TraceWriter(path, self.name)

    # -- one exchange ----------------------------------------------------------------------
    def _on_packet(self, sending: bool, data: bytes) -> bytes:
        """pymodbus's trace_packet hook: statistics and tracers. On receiving, pymodbus hands
        over its whole buffer so far; only the bytes new since the last call are counted."""
        if sending:
            self._rx_prev = b""
            self.bytes_sent += len(data)
            self.frame_s += len(data) * self._byte_s + self._gap_s
            if self.tracers:
                self.emit("tx", data)
        else:
            prev = self._rx_prev
            new = data[len(prev):] if prev and data.startswith(prev) else data
            if not prev:                # the first bytes of an answer: its frame's t3.5
                self.frame_s += self._gap_s
            self._rx_prev = data
            self._rx = len(data)
            self.bytes_received += len(new)
            self.frame_s += len(new) * self._byte_s
            if self.tracers and new:
                self.emit("rx", new)
        return data

    def _drop(self) -> None:
        self.client.close()
        self._mapped.clear()

    def _resync(self) -> None:
        # A late or partial answer must not be taken for the next request's answer: on TCP
        # start a fresh connection; on a serial line drop whatever is in the input buffer.
        if self.transport == "tcp":
            self._drop()
            return
        sock = getattr(self.client, "socket", None)
        if sock is not None:
            try:
                sock.reset_input_buffer()
            except (OSError, serial.SerialException):
                self._drop()

    def _hung_up(self) -> bool:
        sock = getattr(self.client, "socket", None)
        try:
            fd = sock.fileno() if sock is not None else None
        except (AttributeError, OSError, serial.SerialException):
            return False
        if fd is None:
            return False
        poller = select.poll()
        poller.register(fd, select.POLLIN)
        return any(ev & (select.POLLHUP | select.POLLERR) for _, ev in poller.poll(0))

    def once(self, device: str, unit: int, where: str, call, fc: int | None = None):
        """Run one request ``call()`` (a pymodbus client method call); map failures to errors.

        ``fc`` is the request's function code: an answer with another one is a late answer
        to an earlier request (or a garbled frame), never this request's answer."""
        with self.lock:
            self._rx = 0
            self.transactions += 1
            try:
                rr = call()
            except Exception as exc:  # noqa: BLE001 - _failed re-raises what it does not map
                self._failed(device, where, exc)
            return self._checked(device, where, rr, fc)

    def _failed(self, device: str, where: str, exc: Exception):
        """Raise the typed error for ``exc``, raised by a pymodbus request (others re-raised)."""
        if isinstance(exc, ConnectionException):
            self._drop()
            raise DeviceDisconnected(device, f"link {self.port} lost or cannot "
                                     f"be opened ({_short(exc)})", where) from None
        if isinstance(exc, ModbusIOException):
            got = self._rx
            self._resync()
            if got:
                raise ProtocolError(device, f"{got} bytes received but no valid "
                                    f"frame (bad CRC or garbled answer)", where) from None
            if self.transport == "rtu" and self._hung_up():
                self._drop()
                raise DeviceDisconnected(device, f"serial line {self.port} hung "
                                         f"up", where) from None
            raise DeviceTimeout(device, f"no answer within "
                                f"{self.settings.timeout:g} s", where) from None
        if isinstance(exc, (OSError, serial.SerialException)):
            self._drop()
            raise DeviceDisconnected(device, f"link {self.port} failed "
                                     f"({exc})", where) from None
        if isinstance(exc, ModbusException):
            self._resync()
            raise ProtocolError(device, f"{_short(exc)}", where) from None
        if isinstance(exc, (struct.error, IndexError)):
            # pymodbus's decoders trip on a frame whose function code or length was
            # garbled (TCP has no checksum to catch it first): a bad frame, not a crash
            self._resync()
            raise ProtocolError(device, f"undecodable answer ({exc})", where) from None
        raise exc

    def _checked(self, device: str, where: str, rr, fc: int | None, count: int | None = None):
        """``rr`` if it answers a request of function code ``fc`` (and, for a read, carries
        ``count`` registers); else the typed error (exception response, garbled frame)."""
        if count is not None and not rr.isError() and len(rr.registers) < count:
            # a garbled function code decodes as another response: a bad frame, re-read it
            self._resync()
            raise ProtocolError(device, f"asked {count} registers, got {len(rr.registers)}", where)
        if rr.isError():
            code = getattr(rr, "exception_code", None)
            if code not in _EXC_NAMES or (fc is not None and rr.function_code != fc | 0x80):
                # TCP has no checksum: a function code garbled into 0x80+ reads as an
                # exception response. One no device sends is a bad frame, not a refusal.
                self._resync()
                raise ProtocolError(device, f"garbled answer: function code "
                                    f"{rr.function_code}, exception code {code}", where)
            name = _EXC_NAMES[code]
            self.stats["exceptions"] += 1
            raise DeviceFault(device, f"exception response {code} ({name})", where)
        if fc is not None and rr.function_code != fc:
            self._resync()
            raise ProtocolError(device, f"answer has function code {rr.function_code}, "
                                f"request {fc} (a late answer or a garbled frame)", where)
        return rr

    def transact(self, device: str, unit: int, where: str, call, *, resend: bool,
                 fc: int | None = None, attempts: int | None = None, first: DeviceError | None = None):
        """``once``, re-sent (retry class ``safe``) up to ``retries`` times when ``resend``
        (idempotent requests); sent once otherwise.

        A device's exception answer is final (the device said no); a timeout, a garbled
        answer or a lost link is re-sent on a fresh attempt (a new connection on TCP).
        ``attempts`` overrides the count; ``first``: the error of an attempt the caller
        already made (counted).
        """
        if not resend and first is None:
            return self.once(device, unit, where, call, fc)
        if attempts is None:
            attempts = 1 + self.settings.retries
        return attempt(lambda: self.once(device, unit, where, call, fc), SAFE, attempts=attempts,
                       owner=self, first=first, ambiguous=_RESENT)

    # -- typed requests ----------------------------------------------------------------------
    def read(self, device: str, unit: int, table: str, address: int, count: int,
             what: str = "", where: str | None = None) -> list[int]:
        """Read ``count`` registers from ``table`` ('holding'/'input') at ``address`` (retried).

        ``where`` (the error location) may be passed precomputed by a poll loop."""
        if where is None:
            where = where_of(unit, table, address, count, what)
        with self.lock:
            return self.read_block(device, unit, table == "holding", address, count, where)[:count]

    def read_block(self, device: str, unit: int, holding: bool, address: int, count: int,
                   where: str) -> list[int]:
        """The fast path of every read (a poll's): ``count`` registers at ``address`` of unit
        ``unit`` (holding registers, FC03, or input registers, FC04), with at least ``count``
        words returned, retried as :meth:`read` is. The first attempt is one pymodbus call and
        two compares; anything unusual goes to :meth:`read_failed`. Call it with ``lock``
        held (a poll holds it across its reads); ``where`` is the error location, precomputed."""
        self._rx = 0
        self.transactions += 1
        try:
            rr = (self.client.read_holding_registers if holding
                  else self.client.read_input_registers)(address, count=count, device_id=unit)
        except Exception as exc:  # noqa: BLE001 - read_failed re-raises what it does not map
            return self.read_failed(device, unit, holding, address, count, where, exc=exc)
        regs = rr.registers if rr.function_code == (3 if holding else 4) else []
        if len(regs) >= count:
            return regs
        return self.read_failed(device, unit, holding, address, count, where, rr=rr)

    def sample_to_answer_s(self, count: int) -> float:
        """Rig-clock time from a device reading its registers to its answer to a read of
        ``count`` registers arriving here: the instant a reading was taken is the answer's
        arrival less this. On TCP the answer's half of the round-trip ``latency_s`` (a request
        and its answer cross the same stack, half before the device acts and half after); on
        RTU the answer frame (address, function code, byte count, the registers, CRC:
        ``5 + 2 * count`` bytes, and its t3.5, ``timebase.wire.rtu_frame_s``), then the
        link's ``latency_s`` (an adapter's latency timer holds the answer, after the device)."""
        if self.transport == "tcp":
            return self.latency_s / 2
        return rtu_frame_s(5 + 2 * count, self.settings.baudrate) + self.latency_s

    def ensure_mapping(self, device: str, unit: int, config_address: int, mapping: tuple) -> None:
        """Write a drive's address mapping (the addresses its mapped block reads) unless this
        connection has written it already (it is forgotten when the connection drops)."""
        if self._mapped.get(unit) != mapping:
            self.write(device, unit, config_address, list(mapping), resend=True, what="address mapping")
            self._mapped[unit] = mapping

    def read_failed(self, device: str, unit: int, holding: bool, address: int, count: int,
                    where: str, *, exc: Exception | None = None, rr=None) -> list[int]:
        """The rest of a read whose first attempt raised ``exc`` or answered ``rr`` without
        the registers: that attempt's typed error, then the retries (call with the lock held)."""
        fc = 3 if holding else 4
        try:
            if exc is not None:
                self._failed(device, where, exc)
            self._checked(device, where, rr, fc, count)
            raise AssertionError("unreachable")  # pragma: no cover - _checked raised
        except _RESENT as err:
            first = err
        if not self.settings.retries:
            raise first
        fn = self.client.read_holding_registers if holding else self.client.read_input_registers

        def call():
            return self._checked(device, where, fn(address, count=count, device_id=unit), fc, count)

        return self.transact(device, unit, where, call, resend=True, fc=fc, first=first).registers[:count]

    def write(self, device: str, unit: int, address: int, words: list[int], *, resend: bool,
              what: str = "") -> None:
        """Write holding registers (FC06 for one word, FC16 for several)."""
        where = where_of(unit, "holding", address, len(words), what)
        if len(words) == 1:
            call = lambda: self.client.write_register(address, words[0], device_id=unit)  # noqa: E731
        else:
            call = lambda: self.client.write_registers(address, list(words), device_id=unit)  # noqa: E731
        self.transact(device, unit, where, call, resend=resend, fc=6 if len(words) == 1 else 16)

    def write_coil(self, device: str, unit: int, address: int, value: bool, *, resend: bool,
                   what: str = "") -> None:
        """Force one coil (FC05)."""
        where = f"unit {unit}, coil {address}" + (f" ({what})" if what else "")
        self.transact(device, unit, where,
                      lambda: self.client.write_coil(address, value, device_id=unit), resend=resend,
                      fc=5)

    # -- batched reads (drivers.base.BatchedReads) --------------------------------------------
    def poll(self, key: tuple, compile_poll):
        """Run the compiled poll kept under ``key`` (the devices it reads, compared by
        identity), compiling it first with ``compile_poll()`` when there is none; under the lock."""
        with self.lock:
            poll = self._polls.get(key)
            if poll is None:
                if len(self._polls) > 256:
                    self._polls.clear()
                poll = self._polls[key] = compile_poll()
            return poll()

    def axis_statuses(self, axes):
        """Status of several axes on this link: one read per unit where the maps allow."""
        poll = self._polls.get(("status", *axes))
        if poll is None:        # first time for these axes: their class compiles the plan
            return type(axes[0]).batch_read(self, axes)
        with self.lock:
            return poll()

    def read_encoders(self, encoders):
        """Readings of several encoders on this link: one read per unit where the maps allow."""
        poll = self._polls.get(("position", *encoders))
        if poll is None:
            return type(encoders[0]).batch_read(self, encoders)
        with self.lock:
            return poll()


def _short(exc: Exception) -> str:
    text = str(exc).replace("Modbus Error: ", "").strip()
    return text.splitlines()[0] if text else type(exc).__name__


__all__ = ["ModbusLink", "LinkSettings", "parse_tcp", "where_of"]
