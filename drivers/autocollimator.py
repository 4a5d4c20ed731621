"""Truth sensor: a Möller-Wedel ELCOMAT two-axis electronic autocollimator over RS-232.

Follows the ELCOMAT 3000 RS-232 remote-control format (Möller-Wedel Optical operating
instructions, "RS 232 interface"), as implemented by the public EPICS drivers
``dls-controls/elcomat3000`` / ``ADElcomat`` and LNLS's ``Elcomat`` class, from which the
details below were taken and cross-checked (the manual's own text was not at hand):
one-character commands, answers ended by CR, values in arc seconds:

* ``a`` -> ``4 003 <x> <y>``: one absolute measurement (the default here);
* ``r`` -> ``2 103 <x> <y>``: one measurement relative to the zero set on the instrument;
* ``d`` -> ``8 <serial> <day> <month> <year> <focal length mm>``: device data;
* status: last digit 1 = X valid, 2 = Y valid, 3 = both, 0 = none (no reflection, out of
  range); first digit 1 = relative, 0 = absolute.

Devices for: ELCOMAT 3000 / ELCOMAT vario / ELCOMAT HR (same output format); other
instruments need another driver.

Mapping to :class:`~drivers.base.TruthReading` (radians): the instrument's X axis is
mounted to see the E/W optical scan angle, Y the N/S one (docs/architecture.md §3 scan angles)::

    x = sign_x * scale_x * X_arcsec * pi/648000 + offset_x
    y = sign_y * scale_y * Y_arcsec * pi/648000 + offset_y

with per-rig ``sign_*`` (+-1), ``scale_*`` (e.g. 2 when the instrument reports the
mirror's tilt and the optical angle is twice it), offsets (config in degrees, API in
radians) and ``swap_xy`` for an instrument mounted a quarter turn round.

Continuous output (``streams = True``; docs/architecture.md, issue 12 "Capture"):
:meth:`~ElcomatSensor.start_stream` sends ``A`` (``R`` in relative mode), which the
instrument does not answer, and from then on it sends a record (``3 003 <x> <y>``, ``1 103``
relative) at its own rate, as fast as the line carries it at most (fakes/elcomat.py clause
11: 25 a second, the line's limit at 9600 baud about 42). :meth:`~ElcomatSensor.read_stream`
takes what has arrived (a zero-timeout read, ``SerialLink.read_waiting``) and returns every
complete record since the last call, in order, each stamped with the rig-clock time the
instrument sampled it::

    t = (arrival of the record's CR) - serial_s(its bytes and the CR, baudrate) - SAMPLE_TO_OUTPUT_S

The arrival is the clock's time when the bytes were taken off the port, less the wire time
of the bytes that came after the CR in the same read (they were on the line after it): exact
while the line is busy up to the read, late by the line's idle time otherwise (at most the
time since the previous read). On a simulated clock the driver is a clock watcher
(``SimClock.add_watcher``) and takes bytes off the port the moment the emulator wrote them,
so every record's arrival is exact and a run repeats its samples exactly.
``SAMPLE_TO_OUTPUT_S`` (exposure to first byte) is 0: the manual's figure was not at hand
(the EPICS drivers stamp a record when it is read), and the fake measures a record as its
first byte starts (clause 11); a real instrument's exposure and processing delay would be
set here. The adapter's latency timer (``latency_s``) is not subtracted: it delays the
arrival on a real port by up to its value, not a fixed amount.

A record whose status shows an axis invalid, one of the other type (an ``a`` answer), a
malformed or non-ASCII one are skipped, each noted (``note_retry``: the bench logs every
absorbed fault) and counted in ``stream_skipped``: the rules of :meth:`read`, which takes
only a record of its type with both axes valid, without raising (one bad record must not
lose the others). :meth:`~ElcomatSensor.stop_stream` sends ``s`` (the EPICS drivers' stop,
[E] .cpp:243, [AD] .cpp:108: they then flush; the manual's words on a record on the wire at
that moment were not at hand) and reads until the line stays quiet for one longest record's
wire time plus ``latency_s``; the records that came meanwhile are returned by the next
:meth:`read_stream`, and the instrument answers single queries again. :meth:`read` and
:meth:`close` stop a stream left on first.

Split reading (``splits = True``; :mod:`drivers.autocollimator_split`): :meth:`begin_read`
sends the command at a given rig-clock instant (the instrument measures then) and
:meth:`end_read` collects the answer, so that the bench can read the encoders on their own
line meanwhile.

Errors: no answer within ``timeout`` -> DeviceTimeout; malformed answer -> ProtocolError;
status with an invalid axis -> DeviceFault (not retried: a lost reflection persists);
port gone -> DeviceDisconnected. A reading is a query, so timeouts and malformed answers
are retried (``retries``). Known weakness of the format: no checksum (a flipped digit
that still forms a number cannot be detected) and no request id (after a timeout the
driver flushes its input, but an answer later still can be taken for the next one: at
most one reading old).
"""
from __future__ import annotations

import math
import re
import threading

from drivers.autocollimator_split import LONGEST_RECORD, SplitRead
from drivers.base import TruthReading, TruthSensor, note_retry
from timebase.clock import REAL_CLOCK
from drivers.params import ElcomatParams, params_of
from drivers.errors import (ConfigurationError, DeviceDisconnected, DeviceError, DeviceFault, DeviceTimeout,
                            ProtocolError)
from drivers.link import SAFE, attempt
from drivers.serial_io import SerialLink
from timebase.wire import serial_s

ARCSEC = math.pi / 648000.0
_isfinite = math.isfinite
_tuple_new = tuple.__new__
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)"
_MEASUREMENT = re.compile(rf"^([1-4]) ([01]0[0-3]) ({_NUMBER}) ({_NUMBER})$")
SAMPLE_TO_OUTPUT_S = 0.0      # exposure to the record's first byte (module docstring)
_STOP_TRIES = 100             # quiet periods waited for after 's' before the line is judged on
_DEVICE_DATA = re.compile(r"^8 (\d+) (\d{1,2}) (\d{1,2}) (\d{4}) (\d+)$")


def parse_measurement(text: str, device: str = "elcomat", where: str | None = None):
    """``"4 003 -12.5 3.25"`` -> (kind, status, x_arcsec, y_arcsec); ProtocolError if malformed."""
    m = _MEASUREMENT.match(text.strip())
    if m is None:
        raise ProtocolError(device, f"malformed measurement {text[:60]!r}", where)
    x, y = float(m.group(3)), float(m.group(4))
    if not (math.isfinite(x) and math.isfinite(y)):  # a run of digits too long for a float
        raise ProtocolError(device, f"measurement out of any range {text[:60]!r}", where)
    return int(m.group(1)), m.group(2), x, y


class ElcomatSensor(SplitRead, TruthSensor):
    """An ELCOMAT autocollimator on a serial port (device path, PTY path or pyserial URL);
    its split reading (``begin_read`` / ``end_read``) is :mod:`drivers.autocollimator_split`'s."""

    streams = True              # the continuous output (start_stream / read_stream / stop_stream)

    def __init__(self, port: str, *, baudrate: int = 9600, timeout: float = 0.5, retries: int = 2,
                 mode: str = "absolute", scale: tuple[float, float] = (1.0, 1.0),
                 sign: tuple[int, int] = (1, 1), offset: tuple[float, float] = (0.0, 0.0),
                 swap_xy: bool = False, name: str = "elcomat", clock=None, latency_s: float = 0.0):
        self.name = name
        if mode not in ("absolute", "relative"):
            raise ConfigurationError(name, f"mode must be 'absolute' or 'relative', got {mode!r}", "mode")
        if not timeout > 0:
            raise ConfigurationError(name, f"timeout must be > 0 s, got {timeout!r}", "timeout")
        if retries < 0:
            raise ConfigurationError(name, f"retries must be >= 0, got {retries!r}", "retries")
        for key, s in zip(("sign_x", "sign_y"), sign):
            if s not in (1, -1):
                raise ConfigurationError(name, f"{key} must be +1 or -1, got {s!r}", key)
        for key, k in zip(("scale_x", "scale_y"), scale):
            if not (k > 0 and math.isfinite(k)):
                raise ConfigurationError(name, f"{key} must be a positive number, got {k!r}", key)
        self.mode, self.timeout, self.retries = mode, float(timeout), int(retries)
        self.command = b"a" if mode == "absolute" else b"r"
        self._where = self.command.decode()
        self.kind = 4 if mode == "absolute" else 2
        self.scale, self.sign, self.offset, self.swap_xy = tuple(scale), tuple(sign), tuple(offset), swap_xy
        # the polling path's share of the above, fixed at construction like them: the answer
        # it takes whole (kind, both axes valid: what the general parse then checks, in one
        # match), and sign * scale per axis (the mapping's first product, so the same floats)
        self._answer = re.compile(rf"^{self.kind} [01]03 ({_NUMBER}) ({_NUMBER})$")
        self._map = (self.sign[0] * self.scale[0], self.offset[0], self.sign[1] * self.scale[1],
                     self.offset[1], bool(swap_xy))
        self.clock = clock or REAL_CLOCK
        self._closed = False
        # the continuous output: its record type, the records' bytes received and not yet
        # returned (each with its CR's arrival), the bytes after the last CR
        self.baudrate = baudrate
        self._stream_cmd = b"A" if mode == "absolute" else b"R"
        self.stream_kind = 3 if mode == "absolute" else 1
        self._stream_answer = re.compile(rf"^{self.stream_kind} [01]03 ({_NUMBER}) ({_NUMBER})$")
        self._streaming = False
        self._sbuf = bytearray()
        self._slines: list[tuple[bytes, float]] = []
        self._slock = threading.Lock()   # the port's bytes: the engine's thread and clock watchers
        self._serror: DeviceError | None = None
        self.stream_skipped = 0
        self.link = ElcomatLink.shared(port, device=name, baudrate=baudrate, timeout=self.timeout,
                                       clock=self.clock, latency_s=latency_s)

    @classmethod
    def from_config(cls, cfg: dict, *, name: str, clock=None) -> "ElcomatSensor":
        """Keys: ``port``, ``baudrate`` (9600: match the instrument's menu), ``timeout`` (s,
        0.5), ``retries`` (2), ``mode`` ("absolute"|"relative"), ``scale_x``/``scale_y``
        (1), ``sign_x``/``sign_y`` (+1), ``offset_x_deg``/``offset_y_deg`` (0), ``swap_xy``,
        ``latency_s`` (0), ``trace`` (a bus trace file): the model
        :class:`drivers.params.ElcomatParams` checks them."""
        p = params_of("elcomat", cfg, name, ElcomatParams)      # types, bounds, defaults: drivers.params
        if p.port is None:
            raise ConfigurationError(name, "missing key 'port'", "port")
        sensor = cls(p.port, baudrate=p.baudrate, timeout=p.timeout, retries=p.retries,
                     mode=p.mode, scale=(p.scale_x, p.scale_y), sign=(p.sign_x, p.sign_y),
                     offset=(math.radians(p.offset_x_deg), math.radians(p.offset_y_deg)),
                     swap_xy=p.swap_xy, name=name, clock=clock, latency_s=p.latency_s)
        try:
            sensor.link.start_trace(p.trace, name)
        except BaseException:
            sensor.close()
            raise
        return sensor

    # -- transport -------------------------------------------------------------------
    @property
    def transactions(self) -> int:
        """Requests sent on this sensor's port (its link's count)."""
        return self.link.transactions

    def _query(self, command: bytes, where: str | None = None) -> str:
        where = where or command.decode()
        if self._closed:
            raise DeviceDisconnected(self.name, "port closed", where)
        link = self.link
        link.flush_input()      # no request ids: drop anything stale first
        line = link.exchange(command + b"\r\n", b"\r", self.name, where, "no answer").strip(b"\n ")
        while not line:
            line = link.exchange(None, b"\r", self.name, where, "no answer").strip(b"\n ")
        try:
            return line.decode("ascii")
        except UnicodeDecodeError:
            raise ProtocolError(self.name, f"non-ASCII answer {line[:60]!r}", where) from None

    def _query_retried(self, command: bytes, parse, where: str | None = None, first=None):
        """``parse(answer)`` of ``command``, the query repeated after a timeout or a malformed
        answer (retry class ``safe``, ``retries``). ``first``: the error of an attempt already
        made, counted."""
        return attempt(lambda: parse(self._query(command, where)), SAFE, attempts=1 + self.retries,
                       owner=self, first=first)

    # -- TruthSensor -----------------------------------------------------------------
    def _parse_reading(self, text: str):
        kind, status, x, y = parse_measurement(text, self.name, self._where)
        if kind != self.kind:
            raise ProtocolError(self.name, f"answer of type {kind}, expected {self.kind}: {text[:60]!r}",
                                self._where)
        return x, y, status

    def read_arcsec(self) -> tuple[float, float, str]:
        """One raw measurement: (X arcsec, Y arcsec, status) as the instrument reports it."""
        try:                # the first attempt on its own (the polling path); then the retries
            x, y, status = self._parse_reading(self._query(self.command, self._where))
        except (DeviceTimeout, ProtocolError) as exc:
            x, y, status = self._read_retried(exc)
        if status[2] != "3":
            self._invalid(status)
        return x, y, status

    def _read_retried(self, first: DeviceError) -> tuple[float, float, str]:
        """The rest of a reading whose first attempt raised ``first`` (counted as attempt 0):
        the retries."""
        return self._query_retried(self.command, self._parse_reading, self._where, first=first)

    def _invalid(self, status: str):
        valid = int(status[2])
        missing = {0: "X and Y", 1: "Y", 2: "X"}[valid]
        raise DeviceFault(self.name, f"no valid {missing} measurement (status {status}: "
                                     "no reflection or out of range)", self._where)

    def read(self) -> TruthReading:
        """Both angles in rad (mapping in the module docstring), at the clock time of the answer."""
        if self._streaming:
            self.stop_stream()
        try:                # read_arcsec's first attempt, inlined (the polling path)
            text = self._query(self.command, self._where)
            m = self._answer.match(text)    # the usual answer: this kind, both axes valid
            if m is not None:
                xs, ys = m.groups()
                xa, ya = float(xs), float(ys)
                if not (_isfinite(xa) and _isfinite(ya)):
                    m = None                # the general parse raises: out of any range
            if m is None:                   # anything else: the general parse judges it
                xa, ya, status = self._parse_reading(text)
                if status[2] != "3":
                    self._invalid(status)   # DeviceFault: not retried
        except (DeviceTimeout, ProtocolError) as exc:
            xa, ya, status = self._read_retried(exc)
            if status[2] != "3":
                self._invalid(status)
        t = self.clock.now()
        kx, ox, ky, oy, swap = self._map
        if swap:
            xa, ya = ya, xa
        return _tuple_new(TruthReading, (kx * xa * ARCSEC + ox, ky * ya * ARCSEC + oy, t))   # make_truth

    def device_info(self) -> dict:
        """Serial number, calibration date (dd, mm, yyyy) and focal length (mm), from ``d``."""
        def parse(text):
            m = _DEVICE_DATA.match(text.strip())
            if m is None:
                raise ProtocolError(self.name, f"malformed device data {text[:60]!r}", "d")
            return {"serial": int(m.group(1)), "date": (int(m.group(2)), int(m.group(3)), int(m.group(4))),
                    "focal_length_mm": int(m.group(5))}
        return self._query_retried(b"d", parse)

    # -- continuous output ---------------------------------------------------------------
    @property
    def streaming(self) -> bool:
        """True between :meth:`start_stream` and :meth:`stop_stream`."""
        return self._streaming

    def _settle(self) -> None:
        """On a simulated clock, wait until the emulator has acted on what was written (a
        command without an answer gives no other sign); nothing on a real clock."""
        settle = getattr(self.clock, "settle", None)
        if settle is not None:
            settle()

    def start_stream(self) -> None:
        """Start the continuous output (``A``, or ``R`` in relative mode; no answer)."""
        if self._closed:
            raise DeviceDisconnected(self.name, "port closed", self._stream_cmd.decode())
        if self._streaming:
            return
        self.link.flush_input()
        with self._slock:               # records a stop drained and nobody read are kept
            self._sbuf.clear()
            self._serror = None
        self._streaming = True
        add = getattr(self.clock, "add_watcher", None)
        if add is not None:
            add(self._watch)
        try:
            self.link.write(self._stream_cmd + b"\r\n", self.name, self._stream_cmd.decode())
            self._settle()
        except BaseException:
            self._end_stream()
            raise

    def _end_stream(self) -> None:
        self._streaming = False
        remove = getattr(self.clock, "remove_watcher", None)
        if remove is not None:
            remove(self._watch)

    def _watch(self) -> None:
        """The simulated clock's watcher: take the bytes off the port at the time they came.
        Never raises into the clock; an error is kept for the next :meth:`read_stream`."""
        if not self._streaming or self._serror is not None:
            return
        try:
            self._pump()
        except DeviceError as exc:
            self._serror = exc

    def _pump(self) -> int:
        """Take every byte waiting; cut the complete records, each with its CR's arrival
        (module docstring). Returns the number of bytes taken."""
        with self._slock:
            data = self.link.read_waiting(self.name, "stream")
            if not data:
                return 0
            now = self.clock.now()
            buf = self._sbuf
            buf += data
            total, pos, byte_s = len(buf), 0, serial_s(1, self.baudrate)
            while True:
                i = buf.find(b"\r", pos)
                if i < 0:
                    break
                self._slines.append((bytes(buf[pos:i]), now - (total - i - 1) * byte_s))
                pos = i + 1
            del buf[:pos]
            return len(data)

    def read_stream(self) -> list[TruthReading]:
        """Every record received since the last call, in order, as readings stamped with the
        time the instrument sampled them (module docstring); never waits for more."""
        err = self._serror
        if err is not None:
            self._serror = None
            self._end_stream()
            raise err
        if self._streaming:
            if self._closed:
                raise DeviceDisconnected(self.name, "port closed", "stream")
            try:
                self._pump()
            except DeviceError:
                self._end_stream()          # the port is gone: so is the stream
                raise
        with self._slock:
            lines, self._slines = self._slines, []
        out = []
        for raw, end in lines:
            r = self._stream_reading(raw, end)
            if r is not None:
                out.append(r)
        return out

    def _skip(self, why: str) -> None:
        self.stream_skipped += 1
        note_retry(self, f"{self.name}: stream record skipped: {why}")

    def _stream_reading(self, raw: bytes, end: float) -> TruthReading | None:
        """One record as a reading (None: skipped by the rules of :meth:`read`, noted)."""
        t = end - serial_s(len(raw) + 1, self.baudrate) - SAMPLE_TO_OUTPUT_S
        line = raw.strip(b"\n ")
        if not line:
            return None               # a stray LF: no record
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            self._skip(f"non-ASCII record {line[:60]!r}")
            return None
        m = self._stream_answer.match(text)
        xa = ya = math.nan
        if m is not None:
            xa, ya = float(m.group(1)), float(m.group(2))
        if not (_isfinite(xa) and _isfinite(ya)):
            try:
                kind, status, xa, ya = parse_measurement(text, self.name, "stream")
            except ProtocolError as exc:
                self._skip(exc.message)
                return None
            if kind != self.stream_kind:
                self._skip(f"record of type {kind}, expected {self.stream_kind}: {text[:60]!r}")
                return None
            if status[2] != "3":
                missing = {"0": "X and Y", "1": "Y", "2": "X"}.get(status[2], "X and Y")
                self._skip(f"no valid {missing} measurement (status {status}): {text[:60]!r}")
                return None
        kx, ox, ky, oy, swap = self._map
        if swap:
            xa, ya = ya, xa
        return _tuple_new(TruthReading, (kx * xa * ARCSEC + ox, ky * ya * ARCSEC + oy, t))

    def stop_stream(self) -> None:
        """End the continuous output (``s``) and wait until the line is quiet: the records
        that came meanwhile are kept for the next :meth:`read_stream`; single queries are
        answered again afterwards."""
        if not self._streaming:
            return
        quiet = serial_s(LONGEST_RECORD, self.baudrate) + self.link.latency_s
        try:
            self.link.write(b"s\r\n", self.name, "s")
            self._settle()
            self._pump()
            for _ in range(_STOP_TRIES):
                self.clock.sleep(quiet)
                if not self._pump():
                    break
            else:
                raise DeviceFault(self.name, "continuous output still running after 's' "
                                             f"({_STOP_TRIES} x {quiet * 1e3:.1f} ms)", "s")
        finally:
            self._end_stream()
            with self._slock:
                if self._sbuf.strip(b"\n "):
                    self._skip(f"record cut short by the stop {bytes(self._sbuf[:60])!r}")
                self._sbuf.clear()

    def close(self) -> None:
        """Release the port (the instrument has no motor to stop; a stream is stopped)."""
        if not self._closed:
            self.abandon_read()
            if self._streaming:
                try:
                    self.stop_stream()
                except DeviceError:
                    pass
            self._closed = True
            self.link.release()


class ElcomatLink(SerialLink):
    """The serial port of one ELCOMAT (a :class:`~drivers.serial_io.SerialLink`: opened,
    counted and traced as every link). One sensor per port: the format has no request ids,
    so two sensors asking on one line could take each other's answers."""

    @classmethod
    def shared(cls, port: str, *, device: str, baudrate: int, timeout: float, clock=None,
               latency_s: float = 0.0) -> "ElcomatLink":
        def agree(link):
            raise ConfigurationError(device, f"port {port} is already open for another truth "
                                     "sensor (one ELCOMAT per port)", "port")

        return super().shared_by_key(port, lambda: cls(port, name=f"elcomat@{port}", device=device,
                                                baudrate=baudrate, timeout=timeout, clock=clock,
                                                latency_s=latency_s),
                              agree)
