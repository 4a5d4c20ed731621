"""The ELCOMAT's split reading: the command sent at a chosen instant, the answer collected
later (:class:`SplitRead`, a part of :class:`drivers.autocollimator.ElcomatSensor`).

Why: the instrument is on its own serial line, so its command and answer can be on that
line while the bench reads the encoders on theirs. The instrument measures as its command
begins to arrive (fakes/elcomat.py clause 17), so a command sent when an encoder samples
measures the mirror at that encoder's instant: on a ringing mirror, the difference between
an encoder reading and a truth reading taken one after the other is real motion, not error.

* :meth:`SplitRead.begin_read` ``(at)``: the command (``a``, ``r`` in relative mode) is sent
  when the rig clock reaches ``at`` (now if None or past). On a simulated clock by a clock
  event (``SimClock.call_at``), run by whichever thread's sleep crosses ``at`` (on a bench
  reading encoders meanwhile, the encoders' emulator charging their wire): the port is
  marked concurrent (``SimClock.set_concurrent``: its emulator then charges the answer as a
  clock event, not a sleep) before the bytes are written, and the event returns once that
  port's emulator has acted on them (``SimClock.settle(port)``): the clock stands still from
  the write to the measurement, so the instant measured is ``at`` exactly, whatever the
  threads do. On a real clock a thread sends it at ``at`` (a real instrument's line runs
  beside the other whatever the host does).
* :meth:`SplitRead.end_read`: the answer, parsed as :meth:`~drivers.autocollimator.ElcomatSensor.read`
  parses it; the reading's ``t`` is the instant the command was sent (the instrument's
  sample), not the answer's arrival. It waits only for what of the answer's wire time is
  left: on a simulated clock it moves the clock event by event (``SimClock.run_until``) until
  the answer is in, at most until the longest answer could have ended (the command's bytes,
  the link's ``latency_s``, ``LONGEST_RECORD`` bytes back); an answer not in by then is
  waited for as :meth:`read` waits (the link's timeout, real time, the clock standing), one
  in only after that timeout (a late answer: the emulator's write held back in real time)
  is taken for none, as a port read would have given up on it, and a timeout or a
  malformed answer is retried as :meth:`read` retries (one after the other,
  the port no longer concurrent). On a real clock it is the link's usual wait.
"""
from __future__ import annotations

import math
import threading
import time
from typing import Any

from drivers.base import TruthReading
from drivers.errors import DeviceDisconnected, DeviceError, DeviceTimeout, ProtocolError
from timebase.wire import serial_s

ARCSEC = math.pi / 648000.0   # as drivers.autocollimator's: the same floats as read()
LONGEST_RECORD = 32           # a record's bytes at most: "3 003 -99999.999 -99999.999" CR is 28


class _Pending:
    """One split reading between begin_read and end_read."""

    __slots__ = ("at", "sent", "error", "done", "thread")

    def __init__(self, at: float | None):
        self.at = at
        self.sent: float | None = None          # rig-clock time the command was written
        self.error: BaseException | None = None
        self.done = threading.Event()            # the command's send was attempted
        self.thread: threading.Thread | None = None


class SplitRead:
    """begin_read / end_read of an ELCOMAT (module docstring). The sensor provides ``link``,
    ``clock``, ``command``, ``name``, ``timeout``, ``_where``, ``_closed``, ``_streaming``,
    ``stop_stream``, ``_parse_reading``, ``_invalid``, ``_read_retried`` and ``_map``."""

    splits = True               # begin_read / end_read (the engine overlaps them with the encoders)
    _pending: _Pending | None = None

    # the sensor's (drivers.autocollimator.ElcomatSensor)
    name: str
    link: Any
    clock: Any
    command: bytes
    _where: str
    _closed: bool
    _streaming: bool
    _map: tuple

    def stop_stream(self) -> None:
        raise NotImplementedError

    def _parse_reading(self, text: str) -> tuple[float, float, str]:
        raise NotImplementedError

    def _invalid(self, status: str) -> None:
        raise NotImplementedError

    def _read_retried(self, first: DeviceError) -> tuple[float, float, str]:
        raise NotImplementedError

    def begin_read(self, at: float | None = None) -> None:
        """Send the measuring command when the rig clock reaches ``at`` (now if None or
        past); :meth:`end_read` collects the answer. A reading begun and not ended is
        abandoned (its answer dropped) by the next begin_read."""
        if self._streaming:                 
            self.stop_stream()              
        if self._closed:                    
            raise DeviceDisconnected(self.name, "port closed", self._where)
        if self._pending is not None:
            self.abandon_read()
        p = self._pending = _Pending(at)
        clock = self.clock                  
        if at is None or at <= clock.now():
            self._send(p)
        elif callable(getattr(clock, "call_at", None)):
            clock.call_at(at, lambda: self._send(p))
        else:
            p.thread = threading.Thread(target=self._send_later, args=(p,),
                                        name=f"{self.name}-begin-read", daemon=True)
            p.thread.start()

    def _send_later(self, p: _Pending) -> None:
        clock = self.clock                  
        assert p.at is not None
        left = p.at - clock.now()
        if left > 0:
            time.sleep(left)
        self._send(p)

    def _send(self, p: _Pending) -> None:
        """Write the command (in a clock event or a thread: never raises; an error is kept
        for :meth:`end_read`)."""
        if p is not self._pending or p.done.is_set():
            return                            # abandoned, or sent already
        link, clock = self.link, self.clock 
        try:
            link.flush_input()                # no request ids: drop anything stale first
            mark = getattr(clock, "set_concurrent", None)
            if mark is not None:
                mark(link.url, True)
            p.sent = clock.now()
            link.send_request(self.command + b"\r\n", self.name, self._where)
            settle = getattr(clock, "settle", None)
            if settle is not None:
                settle(link.url)              # the emulator has measured, the clock at p.sent
        except BaseException as exc:  # noqa: BLE001 - kept for end_read, never into the clock
            p.error = exc
        finally:
            p.done.set()

    def _unmark(self) -> None:
        mark = getattr(self.clock, "set_concurrent", None) 
        if mark is not None:
            mark(self.link.url, False)      

    def abandon_read(self) -> None:
        """Drop a reading begun and not ended (its command not sent, or its answer left)."""
        p, self._pending = self._pending, None
        if p is not None and p.thread is not None:
            p.thread.join()
        self._unmark()

    def end_read(self) -> TruthReading:
        """The reading begun by :meth:`begin_read` (module docstring): both angles in rad,
        at the rig-clock time the command was sent."""
        p = self._pending
        if p is None:
            raise RuntimeError(f"{self.name}: end_read without begin_read")
        clock, link = self.clock, self.link 
        run_until = getattr(clock, "run_until", None)
        try:
            if p.thread is not None:
                p.thread.join()
            if not p.done.is_set() and run_until is not None:
                run_until(p.done.is_set, p.at)          # the clock has not reached ``at`` yet
            if not p.done.is_set():                     # a clock with neither events nor thread
                self._send(p)
            try:
                if p.error is not None:
                    raise p.error
                if run_until is not None:
                    assert p.sent is not None
                    latest = (p.sent + serial_s(len(self.command) + 2, link.baudrate)
                              + link.latency_s + serial_s(LONGEST_RECORD, link.baudrate))
                    if run_until(lambda: link.has_line(b"\r", self.name, self._where), latest) \
                            and link.past_deadline():
                        # it came, but after the timeout (a late answer, real time): as a
                        # port read would have given up, so does this
                        raise DeviceTimeout(self.name, f"no answer within {link.timeout:g} s", self._where)
                self._unmark()
                line = b""
                while not line:
                    line = link.exchange(None, b"\r", self.name, self._where, "no answer").strip(b"\n ")
                try:
                    text = line.decode("ascii")
                except UnicodeDecodeError:
                    raise ProtocolError(self.name, f"non-ASCII answer {line[:60]!r}", self._where) from None
                xa, ya, status = self._parse_reading(text)
                t = p.sent if p.sent is not None else clock.now()
            except (DeviceTimeout, ProtocolError) as exc:
                self._unmark()
                xa, ya, status = self._read_retried(exc)
                t = clock.now()
        finally:
            self._pending = None
            self._unmark()
        if status[2] != "3":
            self._invalid(status)
        kx, ox, ky, oy, swap = self._map
        if swap:
            xa, ya = ya, xa
        return TruthReading(kx * xa * ARCSEC + ox, ky * ya * ARCSEC + oy, float(t))
