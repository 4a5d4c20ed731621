"""Serial links (Zaber ASCII, ELCOMAT): a pyserial port shared through :class:`drivers.link.Link`,
and the one line reader both drivers use.

The port is opened with ``serial.serial_for_url``, so a device path, a PTY path,
``socket://host:port`` and ``loop://`` all work. A malformed URL or setting is a
:class:`~drivers.errors.ConfigurationError`; a port that cannot be opened (no such device,
connection refused) is :class:`~drivers.errors.PortUnavailable`; both name the device and the
``port`` key.

The reading rule (:meth:`SerialLink.exchange`): take every byte already waiting
(``in_waiting``), or block for the first one, into a buffer the link keeps, until the line's
end is in it; the line is returned and bytes after it (the start of the next line) stay in
the buffer. The exchange's deadline (``time.monotonic()``) is checked before each read.

The port's ``timeout`` bounds each blocking read. Setting it is not free: pyserial
reconfigures a POSIX port (``tcgetattr``/``tcsetattr`` and more) on every assignment, which
on a fast link cost the drivers a tenth of their rate when it was done before every read.
So it is set only when it is off the time left to the deadline by more than a slack
(:func:`slack_s`: 5 ms, or a tenth of the timeout if that is less): a read then ends at
most that slack after the deadline, or wakes early and the loop reads again. The link
compares with the value it last set (``_port_timeout``, the open timeout at first), not
with ``ser.timeout`` (a Python property call on each read): it alone sets the timeout.

Speed: this is the polling path of both drivers (one request, one reply line, thousands of
times a second), so :meth:`~SerialLink.exchange` writes the request and reads its line in one call, with the statistics kept in plain integer attributes and the trace
hook tested (``if self.tracers``) before any record is built.
"""
from __future__ import annotations

import time

import serial

from drivers.errors import ConfigurationError, DeviceDisconnected, DeviceTimeout, PortUnavailable
from drivers.link import Link
from timebase.wire import serial_s

SLACK_S = 0.005
_monotonic = time.monotonic     # the polling path's clock for I/O deadlines, looked up once


def slack_s(timeout: float) -> float:
    """How far a blocking read may end past the deadline of a ``timeout`` second exchange."""
    return min(SLACK_S, timeout / 10.0)


def open_port(url: str, *, device: str, baudrate: int, timeout: float):
    """``serial.serial_for_url(url)`` at 8N1 with ``timeout`` for reads and writes; the typed
    errors of the module docstring."""
    try:
        return serial.serial_for_url(url, baudrate=baudrate, bytesize=8, parity="N", stopbits=1,
                                     timeout=timeout, write_timeout=timeout)
    except ValueError as exc:        # an unknown URL scheme, a baud rate pyserial refuses
        raise ConfigurationError(device, f"cannot open port {url!r}: {exc}", "port") from None
    except (serial.SerialException, OSError) as exc:
        raise PortUnavailable(device, f"cannot open port {url!r}: {exc}", "port") from None


class SerialLink(Link):
    """One serial port: the pyserial object, its read buffer, the reading rule, statistics
    and the trace hook. ``timeout`` (s) bounds each exchange. Every serial link shares one
    key space: a port is open for one kind of device at a time."""

    registry_kind = "serial"

    def __init__(self, url: str, *, name: str, device: str | None = None, baudrate: int,
                 timeout: float, clock=None, latency_s: float = 0.0):
        Link.__init__(self, name, clock, latency_s)
        self._byte_s = serial_s(1, baudrate)  # wire time of one 8N1 byte (timebase.wire)
        self.url = self.port = url
        self.baudrate = baudrate
        self.timeout = float(timeout)
        self._buf = bytearray()
        self._dead: str | None = None
        self._slack = slack_s(self.timeout)
        self._port_timeout = self.timeout     # the port's read timeout, as last set here
        self._deadline = 0.0                  # of the last request (time.monotonic())
        self._ser = open_port(url, device=device or name, baudrate=baudrate, timeout=self.timeout)

    @property
    def closed(self) -> bool:
        return self._ser is None

    def trace_writer(self, path: str, device: str):
        from drivers.trace import TraceWriter

        return TraceWriter(path, self.name)

    def close(self) -> None:
        """Close the port now."""
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except (serial.SerialException, OSError):
                pass
        self.stop_trace()

    def flush_input(self) -> None:
        """Drop what is buffered here and in the port's input (best effort: a dead port
        shows itself on the next read or write)."""
        self._buf.clear()
        ser = self._ser
        if ser is None or self._dead:
            return                  # the next write says so
        try:
            ser.reset_input_buffer()
        except (serial.SerialException, OSError):
            pass

    def exchange(self, data: bytes | None, end: bytes, who: str, where: str | None,
                 nothing: str) -> bytes:
        """Write the request ``data`` (one transaction), then return the next line ended by
        ``end`` (one byte; the line without it), read by the reading rule within the link's timeout. With ``data``
        None, nothing is written and the next line is read before the deadline of the last
        request (a reply that was not the one awaited: the next may be).

        Errors: DeviceTimeout (the write not done, or ``nothing`` -- "no reply" -- within
        the timeout), DeviceDisconnected (the port is gone, or was lost before)."""
        ser = self._ser
        if ser is None or self._dead:
            raise DeviceDisconnected(who, self._dead or "port closed", where)
        if data is not None:
            self.write(data, who, where)
            deadline = self._deadline = _monotonic() + self.timeout   # I/O: real time by nature
        else:
            deadline = self._deadline
        buf = self._buf
        i = buf.find(end)
        if i < 0:
            slack = self._slack
            while i < 0:
                remaining = deadline - _monotonic()
                if remaining <= 0:
                    raise DeviceTimeout(who, f"{nothing} within {self.timeout:g} s", where)
                try:
                    waiting = ser.in_waiting
                    if not waiting:     # block for the first byte, at most until about the deadline
                        t = self._port_timeout      # what ser.timeout is (only this link sets it)
                        if not remaining - slack <= t <= remaining + slack:
                            ser.timeout = remaining
                            self._port_timeout = remaining
                    chunk = ser.read(waiting or 1)
                except (serial.SerialException, OSError) as exc:
                    self._dead = f"port lost: {exc}"
                    raise DeviceDisconnected(who, self._dead, where) from None
                self.bytes_received += len(chunk)
                self.frame_s += len(chunk) * self._byte_s
                if self.tracers and chunk:
                    self.emit("rx", chunk)
                buf += chunk
                i = buf.find(end)
        line = bytes(buf[:i])
        del buf[:i + 1]         # the line and its end (one byte)
        return line

    # -- a device that talks unasked (the ELCOMAT's continuous output) ---------------------
    def write(self, data: bytes, who: str, where: str | None) -> None:
        """Write ``data`` (one transaction) and read nothing back: a command the device does
        not answer. Errors as :meth:`exchange`'s write."""
        ser = self._ser
        if ser is None or self._dead:
            raise DeviceDisconnected(who, self._dead or "port closed", where)
        self.transactions += 1
        self.bytes_sent += len(data)
        self.frame_s += len(data) * self._byte_s
        if self.tracers:
            self.emit("tx", data)
        try:
            ser.write(data)
        except serial.SerialTimeoutException:
            # pyserial also says this when the write went out but the thread got the CPU
            # back only after write_timeout: a slow moment, not a lost port
            raise DeviceTimeout(who, f"write not done within {self.timeout:g} s", where) from None
        except (serial.SerialException, OSError) as exc:
            self._dead = f"port lost on write: {exc}"
            raise DeviceDisconnected(who, self._dead, where) from None

    def send_request(self, data: bytes, who: str, where: str | None) -> None:
        """Write the request ``data`` (one transaction) and return without its answer, which
        a later ``exchange(None, ...)`` takes within the timeout counted from now (a split
        read: the answer is collected after other work). Errors as :meth:`exchange`'s write."""
        self.write(data, who, where)
        self._deadline = _monotonic() + self.timeout

    def past_deadline(self) -> bool:
        """True once the last request's timeout (real time) has run out."""
        return _monotonic() > self._deadline

    def has_line(self, end: bytes, who: str, where: str | None) -> bool:
        """Take every byte waiting into the link's buffer (:meth:`read_waiting`) and say
        whether a line ended by ``end`` is in it; nothing is consumed."""
        self._buf += self.read_waiting(who, where)
        return end in self._buf

    def read_waiting(self, who: str, where: str | None) -> bytes:
        """Every byte that has arrived, without waiting for more: a zero-timeout read. Not
        ``in_waiting``: on a PTY that ioctl misses bytes the kernel has not yet moved to the
        line discipline (more than half the time right after the other end wrote), while
        pyserial's read polls the port, and the poll moves them. The port's timeout is left
        at 0 (:meth:`exchange` sets it again)."""
        ser = self._ser
        if ser is None or self._dead:
            raise DeviceDisconnected(who, self._dead or "port closed", where)
        out = b""
        try:
            if self._port_timeout != 0:
                ser.timeout = 0
                self._port_timeout = 0
            ser.in_waiting          # its ioctl fails on a port that is gone, which a poll does not show
            while True:
                chunk = ser.read(4096)
                out += chunk
                if len(chunk) < 4096:
                    break
        except (serial.SerialException, OSError) as exc:
            self._dead = f"port lost: {exc}"
            raise DeviceDisconnected(who, self._dead, where) from None
        if out:
            self.bytes_received += len(out)
            self.frame_s += len(out) * self._byte_s
            if self.tracers:
                self.emit("rx", out)
        return out
