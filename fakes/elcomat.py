"""A Möller-Wedel ELCOMAT 3000 two-axis electronic autocollimator on a PTY, measuring the plant.

Written from the instrument's RS-232 remote-control format as the public drivers and
simulators speak it (the manual's own text was not at hand; what rests on no source is
marked UNVERIFIED below). One-character commands, each ended by CR, LF or CR LF:

=====  ==========================================  ===============================
 cmd   meaning                                     output (each record ends with CR)
=====  ==========================================  ===============================
 ``a``  one absolute measurement                   ``4 003 <x> <y>``
 ``r``  one measurement relative to the set zero   ``2 103 <x> <y>``
 ``A``  continuous absolute output                 ``3 003 <x> <y>``, repeated
 ``R``  continuous relative output                 ``1 103 <x> <y>``, repeated
 ``s``  stop continuous output                     (nothing)
 ``d``  device data                                ``8 <serial> <dd> <mm> <yyyy> <f>``
=====  ==========================================  ===============================

``<x>``, ``<y>``: the two angles in arc seconds (``%.3f``); ``<f>``: focal length, mm. The
status's last digit says which values are valid (1 = X, 2 = Y, 3 = both, 0 = none: no
reflection, or out of the measuring range); its first digit is 1 for relative values.

Sources: [E] ``dls-controls/elcomat3000`` @5b459ca: its asyn driver
``elcomat3000App/src/elcomat3000.cpp`` (.cpp) and simulator ``etc/simulations/elcomat3000.py``
(sim); [AD] ``dls-controls/ADElcomat`` @05fe62c: ``ADElcomatApp/src/ADElcomat.cpp`` (.cpp)
and ``etc/simulations/elcomat.py`` (sim); [L] LNLS's ``Elcomat`` class (J. Citadini, 2012:
sends ``a``/``r`` + CR LF, accepts only ``4 003`` / ``2 103``); [EU] EURAMET project
"Angle comparison using an autocollimator" (EURAMET.L-K3, an ELCOMAT 3000 as transfer
standard, steps up to +-1000 arcsec); [AL] ALBA's Sardana ``ElcomatCTCtrl.py``
(``ELCOMAT_FREQ = 25``). Tests: F = tests/fakes/test_elcomat_fake.py, S =
tests/fakes/test_elcomat_stream.py, C = tests/contract/test_truth_contract.py, D =
tests/drivers/test_autocollimator_stream.py (pyserial through the driver).

Clause table (clause | source | test):

 1. ``a`` -> one ``4 003 x y`` CR | [E] sim:45-47,76-79, .cpp:222; [L] |
    F test_absolute_measurement_is_the_plant_truth_in_arcsec, C
 2. ``r`` -> one ``2 103 x y`` CR, relative to the zero | [E] sim:37-39,70-73; [L] |
    F test_relative_measurement_uses_the_zero
 3. ``d`` -> ``8 serial dd mm yyyy f`` CR | [E] .cpp:168,294-321; [AD] sim:27-29 |
    F test_device_data
 4. records end with CR; a command ends with CR, LF or CR LF (the EPICS drivers send LF,
    [L] CR LF) | [E] .cpp:47-48; [AD] .cpp:26-27; [L] | F test_crlf_terminators
 5. ``A`` starts continuous absolute output, type-3 records, no other answer | [AD] .cpp:94
    (written, nothing read back), sim:13,30-33; [E] .cpp:209-216, sim:41-43,80-81 |
    S test_stream_absolute_one_record_per_period
 6. ``R`` starts continuous relative output, type-1 records | [E] sim:33-35,74-75 |
    S test_stream_relative_uses_the_zero
 7. ``s`` stops continuous output, no answer; a record on the wire then is not completed |
    [E] .cpp:164,243, sim:65-69; [AD] .cpp:108; the record in flight UNVERIFIED (the driver
    waits for a quiet line either way) | S test_stop_ends_the_stream,
    F test_stop_and_unknown_commands_get_no_answer, D test_stop_stream_leaves_single_reads_working
 8. ``a`` / ``r`` stop continuous output, then answer once | [E] sim:70-79 |
    S test_single_measurement_stops_the_stream, S test_the_driver_reads_through_a_stream_left_on
 9. ``d`` while streaming is answered and the stream goes on | [E] sim:84-85 (no stream
    flag touched) | S test_device_data_while_streaming_leaves_the_stream_on
10. ``A`` while ``R`` streams (or the reverse) switches the stream | UNVERIFIED ([E] sim
    sets both flags) | S test_switching_the_stream_mode
11. one record every 1/25 s (``stream_hz``), never faster than the line carries it (its
    bytes, 8N1, back to back at the baud rate: ``timebase.wire.serial_s``) | rate: [AL]
    (a controller for the instrument itself turns sample counts into time at 25 Hz); [AD]
    sim:16 sends at 250 Hz, but a simulator's sleep is no evidence of the device, and of the
    two the slower is taken (a fake never more lenient); the manual's figure UNVERIFIED. At
    9600 baud a 23-byte record takes 24 ms, so the line alone would carry about 42 a second
    | S test_stream_absolute_one_record_per_period, S test_stream_is_wire_limited,
    S test_stream_rate_at_the_shipped_baud_rates, D test_lines_per_second_against_the_wire
12. status: last digit 1/2/3/0 = X/Y/both/none valid, first digit 1 relative, 0 absolute |
    [E] .cpp:331-350, sim records; [AD] .cpp:323 | F test_out_of_range_axis_is_flagged_invalid
13. measuring range ``range_arcsec`` +-1000 arcsec by default, judged on the absolute angle
    whatever the zero; beyond it the axis is invalid, its value still printed | [EU] shows
    at least +-1000"; the exact bound and the printed value UNVERIFIED |
    F test_default_range_is_the_elcomat_3000s,
    F test_range_applies_to_the_absolute_angle_in_relative_mode
14. anything else (another letter, ``" a"``, ``"aa"``) gets no answer | UNVERIFIED (no
    source shows an error reply) | F test_stop_and_unknown_commands_get_no_answer
15. wire time on the plant clock: each command's bytes (terminator included), each
    answer's and record's bytes at ``baudrate`` (default 9600), plus ``latency_s`` (default
    0) per answered command | timebase/wire.py ``serial_s``; defaults as drivers/params.py
    ``ElcomatParams`` | S test_clock_advance_of_one_transaction,
    S test_clock_advance_of_commands_without_answer,
    S test_simulated_bench_takes_baudrate_and_latency_from_the_device
16. faults: once per answered command and once per streamed record | (the bench's own) |
    F test_faults_on_the_wire, S test_stream_record_faults
17. which moment an ``a`` / ``r`` answer measures: the plant as the command began to arrive
    (at 9600 baud 3 ms before it is complete, within one 1/25 s measurement period); a
    streamed record, the plant when the emulator writes it | UNVERIFIED (no source says
    which exposure an answer holds) | S test_a_reading_is_the_plant_as_the_command_began
18. a client reading another line meanwhile (its port marked concurrent on the simulated
    clock, ``SimClock.set_concurrent``: the bench's split truth read) gets the same answer
    at the same simulated time, charged as a clock event instead of the emulator's sleep,
    so the other line's wire time runs beside it; the answer still waits for the command's
    bytes, ``latency_s`` and its own bytes, and for any answer still on the line before it
    (one line carries one answer at a time); a command written right behind another begins
    when that one's bytes are through, and measures then | timebase/clock.py (RS-232 is two
    lines, one each way: the instrument's line to the host is busy with its answer whatever
    the host does on another port) | S test_a_concurrent_answer_leaves_the_clock_to_the_client,
    S test_concurrent_answers_queue_on_the_line,
    S test_a_concurrent_command_right_behind_another_measures_when_its_bytes_begin

Geometry: X is the instrument's horizontal axis, mounted to see the E/W optical scan
angle; Y the vertical one, the N/S angle: ``x = ew``, ``y = ns`` of ``plant.truth()`` (rad)
in arcsec.

Timing. The emulator charges the wire on the plant's clock (``plant.clock``): a command's
bytes when its line is complete, then ``latency_s`` and the answer's bytes before the
answer is written; the answer holds the plant as the command began (clause 17). The
continuous output never moves the clock itself: record k starts at ``s_k`` (the first when
``A``/``R`` is handled), is written once the clock reaches ``s_k`` + its wire time, and
``s_{k+1}`` is the later of that end and ``s_k + 1/stream_hz``. On a clock with events
(``SimClock.call_at``) record k is measured with the clock at ``s_k`` and written with the
clock at its end, whoever's sleep crosses those times, so the same scan gives the same
records at the same simulated times every run; a record on the wire when the output stops
is not completed. On a clock without events (a real clock) the thread looks every 2 ms and
a record is measured when it is noticed. Commands without an answer (``A``, ``R``, ``s``)
leave the writer unable to tell when they were acted on: on a simulated clock the
emulator is a settler (``SimClock.settle`` returns once every byte sent to it is handled).
On a port the client marks concurrent (clause 18) an answered command's wire time is not
slept: the answer is written by a clock event at the time the sleep would have ended, and
the client moves the clock (an injected ``latency`` fault delays the write by real time, as
elsewhere, in whichever thread runs the event).
The PTY's writes do not block: a stream nobody reads loses bytes, as a UART's receiver
overruns.

Fault injection (one FaultInjector, asked once per answered command and once per streamed
record): latency (real time), no_answer (the answer or record is not sent), garble (this
format has no checksum, so a flipped digit can pass unseen), exception (status "none
valid"), disconnect.
"""
from __future__ import annotations

import math
import os
import select
import threading
import time

from fakes.faults import FaultInjector
from fakes.pty import PtyPort
from timebase.wire import serial_s

ARCSEC = math.pi / 648000.0
FAULT_KINDS = ("latency", "no_answer", "garble", "exception", "disconnect")
MEASURING_RANGE_ARCSEC = 1000.0   # clause 13
STREAM_HZ = 25.0                  # clause 11
# the link's defaults, duplicated from drivers/params.py (ElcomatParams.baudrate; a link's
# latency_s is 0 unless set): fakes may not import drivers
DEFAULT_BAUDRATE = 9600
DEFAULT_LATENCY_S = 0.0
_POLL_S = 0.002                   # how often a stream looks at the clock (real time)
_CR, _LF = 0x0D, 0x0A
_SHORTEST_RECORD = len(b"3 003 0.000 0.000\r")
SINGLE = {b"a": (4, False), b"r": (2, True)}      # command -> (record type, relative)
STREAM = {b"A": (3, False), b"R": (1, True)}
ANSWERED = (b"a", b"r", b"d")                      # the commands that get an answer


class ElcomatEmulator(PtyPort):
    """ELCOMAT 3000 answering ``a``/``r``/``d``, streaming on ``A``/``R`` until ``s``."""

    name = "elcomat"

    def __init__(self, plant, faults: FaultInjector | None = None, seed: int = 0,
                 range_arcsec: float | None = MEASURING_RANGE_ARCSEC, serial_number: int = 1300,
                 focal_length_mm: int = 300, calibrated: tuple[int, int, int] = (12, 1, 2019),
                 baudrate: float = DEFAULT_BAUDRATE, latency_s: float = DEFAULT_LATENCY_S,
                 stream_hz: float = STREAM_HZ):
        if not (baudrate > 0 and math.isfinite(baudrate)):
            raise ValueError(f"elcomat: baudrate must be > 0, got {baudrate!r}")
        if not (latency_s >= 0 and math.isfinite(latency_s)):
            raise ValueError(f"elcomat: latency_s must be >= 0, got {latency_s!r}")
        if not (stream_hz > 0 and math.isfinite(stream_hz)):
            raise ValueError(f"elcomat: stream_hz must be > 0, got {stream_hz!r}")
        super().__init__()
        self.plant = plant
        self.clock = plant.clock
        self.faults = faults or FaultInjector(device="elcomat", seed=seed)
        self.range_arcsec = range_arcsec   # None: no limit (a simulated rig's choice, not a device's)
        self.serial_number = serial_number
        self.focal_length_mm = focal_length_mm
        self.calibrated = calibrated
        self.baudrate = float(baudrate)
        self.latency_s = float(latency_s)
        self.stream_hz = float(stream_hz)
        self.zero = (0.0, 0.0)        # relative-mode zero, arcsec (set on the instrument's keys)
        self.requests = 0             # answered commands
        self.records = 0              # streamed records written
        self.streaming: tuple[int, bool] | None = None   # (record type, relative) while on
        self._next_start = 0.0        # clock time the next streamed record starts
        self._sampled: tuple[float, float] | None = None   # the plant as a/r began to arrive
        self._stream_lock = threading.RLock()   # the stream's state: this thread and clock events
        self._gen = 0                 # bumped on each start and stop: stale events do nothing
        self._evented = callable(getattr(self.clock, "call_at", None))   # a SimClock
        self._busy = False            # bytes taken off the PTY and not yet handled
        self._line_free_at = 0.0      # clause 18: when the last concurrent answer leaves the line
        self._cmd_free_at = 0.0       # ... and when the last concurrent command is in
        self._busy_lock = threading.Lock()
        # a UART drops what its receiver has no room for: the PTY's writes never block (a
        # stream nobody reads must not stall the thread whose sleep wrote the record)
        os.set_blocking(self._master, False)
        settle = getattr(self.clock, "add_settler", None)
        if settle is not None:
            settle(self._settled, self.address)

    def close(self) -> None:
        """Stop the continuous output, the thread, and release every descriptor."""
        with self._stream_lock:
            self.streaming = None
            self._gen += 1
        remove = getattr(self.clock, "remove_settler", None)
        if remove is not None:
            remove(self._settled)
        super().close()

    def disconnect(self) -> None:
        """Injected fault: close the PTY. A streamed record's fault fires in whichever thread
        crossed its time; the serving thread, in ``select`` on the PTY, holds the file open
        (and the port alive) until it wakes, so it is woken."""
        super().disconnect()
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass
        thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=1.0)      # once it is out of select the port is hung up

    # -- the wire ------------------------------------------------------------------------
    def _charge(self, nbytes: int) -> None:
        if nbytes:
            self.clock.sleep(serial_s(nbytes, self.baudrate))

    def _serve(self) -> None:
        """PtyPort's loop, counting every byte received (terminators included) and, on a clock
        without events, running the continuous output between commands. ``_busy`` is set
        (under ``_busy_lock``) before bytes are taken off the PTY and cleared once they are
        handled: what :meth:`_settled` waits for."""
        buf = bytearray()
        while True:
            wait = _POLL_S if (self.streaming is not None and not self._evented) else None
            try:
                ready, _, _ = select.select([self._master, self._wake_r], [], [], wait)
            except (OSError, ValueError):
                return
            if self._wake_r in ready or self._stopping:
                return
            if self._master in ready:
                with self._busy_lock:
                    self._busy = True
                try:
                    try:
                        data = os.read(self._master, 4096)
                    except BlockingIOError:
                        continue
                    except OSError:
                        return
                    if not data:
                        return
                    self._stream_due()        # what was due before these bytes came
                    buf += data
                    self._lines(buf)
                finally:
                    with self._busy_lock:
                        self._busy = False
            if self.disconnected:
                return
            self._stream_due()
            if self.disconnected:
                return

    def _settled(self) -> None:
        """Return once every byte written to the PTY has been read and handled (bounded: 2 s
        real time); the simulated clock's settler (timebase.clock ``settle``)."""
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:
            with self._busy_lock:
                if self._stopping or self.disconnected or self._master < 0:
                    return
                try:
                    pending, _, _ = select.select([self._master], [], [], 0)
                except (OSError, ValueError):
                    return
                if not self._busy and not pending:
                    return
            time.sleep(0.0002)

    def _lines(self, buf: bytearray) -> None:
        while not self.disconnected:
            cuts = [i for i in (buf.find(b"\r"), buf.find(b"\n")) if i >= 0]
            if not cuts:
                return
            i = min(cuts)
            end = i + 1
            if buf[i] == _CR and end < len(buf) and buf[end] == _LF:
                end += 1                  # CR LF: one terminator
            line = bytes(buf[:i])
            del buf[:end]
            if line in ANSWERED and self._evented and self.clock.concurrent(self.address):
                self._concurrent(line, end)       # clause 18
                continue
            # clause 17: a measurement holds the plant as its command began to arrive
            self._sampled = self.plant.truth() if line in SINGLE else None
            self._charge(end)             # the command's bytes, on the wire before it acts
            if line:
                self.handle_line(line)

    # -- commands ------------------------------------------------------------------------
    def handle_line(self, line: bytes) -> None:
        cmd = line
        if cmd == b"s":
            self._set_stream(None)
            return
        if cmd in STREAM:
            self._set_stream(STREAM[cmd])
            return
        if cmd in SINGLE:
            self._set_stream(None)
        elif cmd != b"d":
            return                        # unknown: no answer (clause 14)
        decision = self._request_decision()
        if decision is None:
            return
        if self.latency_s:
            self.clock.sleep(self.latency_s)
        sampled, self._sampled = self._sampled, None
        self._write(self._answer(cmd, decision, sampled), decision)

    def _answer(self, cmd: bytes, decision, sampled) -> str:
        """The answer's text to ``a`` / ``r`` (of the plant ``sampled``) or ``d``."""
        if cmd == b"d":
            dd, mm, yyyy = self.calibrated
            return f"8 {self.serial_number} {dd} {mm} {yyyy} {self.focal_length_mm}"
        kind, relative = SINGLE[cmd]
        return self._measurement(kind, relative, "exception" in decision, sampled)

    def _concurrent(self, cmd: bytes, nbytes: int) -> None:
        """Clause 18: an answered command on a port marked concurrent, its ``nbytes`` (the
        terminator included) just taken off the PTY with the clock standing at the moment
        they were written (the client settles this port before it moves the clock). The
        command begins now, or when the command before it is through on the line to the
        instrument (a clock event then); :meth:`_concurrent_at` measures and answers."""
        begin = max(self.clock.now(), self._cmd_free_at)
        self._cmd_free_at = begin + serial_s(nbytes, self.baudrate)
        if begin > self.clock.now():
            self.clock.call_at(begin, lambda: self._concurrent_at(cmd, nbytes))
        else:
            self._concurrent_at(cmd, nbytes)

    def _concurrent_at(self, cmd: bytes, nbytes: int) -> None:
        """The plant measured as the command begins (now: clause 17); the answer written by
        a clock event once the command's bytes, ``latency_s`` and its own bytes are through,
        after any answer still on the line to the host."""
        if self.disconnected:
            return
        t0 = self.clock.now()
        sampled = self.plant.truth() if cmd in SINGLE else None
        if cmd in SINGLE:
            self._set_stream(None)
        decision = self._request_decision()
        if decision is None:
            return
        body = self._answer(cmd, decision, sampled).encode("ascii")
        if "garble" in decision:
            body = self.faults.garble(body)
        body += b"\r"
        start = max(t0 + serial_s(nbytes, self.baudrate) + self.latency_s, self._line_free_at)
        end = self._line_free_at = start + serial_s(len(body), self.baudrate)
        self.clock.call_at(end, lambda: self._concurrent_write(body, decision))

    def _concurrent_write(self, body: bytes, decision) -> None:
        if "latency" in decision:
            time.sleep(decision.latency_s)   # real time, as clause 16's: the driver's timeout is under test
        self.send(body)

    def _measurement(self, kind: int, relative: bool, invalid: bool, sampled=None) -> str:
        ew, ns = sampled if sampled is not None else self.plant.truth()
        x, y = ew / ARCSEC, ns / ARCSEC
        lim = self.range_arcsec      # the optics' range: absolute angles, whatever the zero
        valid = (1 if lim is None or abs(x) <= lim else 0) | (2 if lim is None or abs(y) <= lim else 0)
        if relative:
            x, y = x - self.zero[0], y - self.zero[1]
        if invalid:
            valid = 0
        return f"{kind} {1 if relative else 0}0{valid} {x:.3f} {y:.3f}"

    def _write(self, text: str, decision) -> None:
        body = text.encode("ascii")
        if "latency" in decision:
            time.sleep(decision.latency_s)   # real time: the driver's timeout is under test
        if "garble" in decision:
            body = self.faults.garble(body)
        body += b"\r"
        self._charge(len(body))
        self.send(body)

    # -- continuous output ---------------------------------------------------------------
    def _set_stream(self, mode: tuple[int, bool] | None) -> None:
        """Start (``mode``: record type, relative), switch or stop (None) the continuous
        output. A new start's first record begins now; a record on the wire when the output
        stops or switches is not completed (clauses 7, 10)."""
        with self._stream_lock:
            if mode == self.streaming:
                return
            self._gen += 1
            self.streaming = mode
            if mode is None:
                return
            self._next_start = self.clock.now()
            if self._evented:
                self._sample_event(self._gen)

    def _text(self) -> str:
        """The next record's text, measured now."""
        kind, relative = self.streaming if self.streaming is not None else (3, False)
        return self._measurement(kind, relative, False)

    def _record(self, decision, text: str) -> bytes:
        """A record's bytes (CR included) with the faults of ``decision`` (same length)."""
        if "exception" in decision:
            text = text[:4] + "0" + text[5:]        # the status's last digit: none valid
        body = text.encode("ascii")
        if "garble" in decision:
            body = self.faults.garble(body)
        return body + b"\r"

    def _sample_event(self, gen: int) -> None:
        """On a clock with events: record k is measured when it starts (the clock at
        ``s_k``), written when its last byte is through (``s_k`` + its wire time); record k+1
        starts at the later of that end and ``s_k + 1/stream_hz`` (clause 11)."""
        with self._stream_lock:
            if gen != self._gen or self.streaming is None or self.disconnected:
                return
            start = self.clock.now()
            text = self._text()
            decision = self.faults.decide(FAULT_KINDS)
            body = self._record(decision, text)
            end = start + serial_s(len(body), self.baudrate)
            self._next_start = max(end, start + 1.0 / self.stream_hz)
            self.clock.call_at(end, lambda: self._write_event(gen, body, decision))
            self.clock.call_at(self._next_start, lambda: self._sample_event(gen))

    def _write_event(self, gen: int, body: bytes, decision) -> None:
        with self._stream_lock:
            if gen != self._gen or self.streaming is None or self.disconnected:
                return                    # stopped while the record was on the wire
            self._deliver(decision, body)

    def _request_decision(self):
        """A request counted and its fault decision, or None when it goes unanswered (the link
        cut, or the answer held back)."""
        self.requests += 1
        decision = self.faults.decide(FAULT_KINDS)
        return None if decision.unanswered(self.disconnect) else decision

    def _deliver(self, decision, body: bytes) -> bool:
        """Send one stream record as the fault decision has it (held back, late, or the
        link cut); False once the link is cut (the stream ends with it)."""
        if decision.unanswered(self.disconnect):
            return "disconnect" not in decision
        if "latency" in decision:
            time.sleep(decision.latency_s)
        self.records += 1
        self.send(body)
        return True

    def _stream_due(self) -> None:
        """On a clock without events (the thread's poll): write every record whose wire time
        has ended by the clock's now, measured when it is noticed (clause 11)."""
        if self._evented:
            return
        with self._stream_lock:
            while self.streaming is not None and not self.disconnected:
                start = self._next_start
                if self.clock.now() < start + serial_s(_SHORTEST_RECORD, self.baudrate):
                    return                    # not even the shortest record is through yet
                text = self._text()
                end = start + serial_s(len(text) + 1, self.baudrate)   # its bytes and the CR
                if self.clock.now() < end:
                    return
                decision = self.faults.decide(FAULT_KINDS)
                body = self._record(decision, text)
                self._next_start = max(end, start + 1.0 / self.stream_hz)
                if not self._deliver(decision, body):
                    return
