"""Reading one line from a pyserial port: what is waiting, up to a deadline.

Used by the ELCOMAT driver; the Zaber link runs the same loop inline in its exchange (one
Python call less on the polling path: keep the two alike). A read takes every byte already
waiting (``in_waiting``), or blocks for the first one; the line's end is searched in a
buffer kept by the caller, so bytes after it (the start of the next line) are kept.

The port's ``timeout`` bounds each blocking read. Setting it is not free: pyserial
reconfigures a POSIX port (``tcgetattr``/``tcsetattr`` and more) on every assignment, which
on a fast link cost the drivers a tenth of their rate when it was done before every read.
So it is set only when it is off the time left to the deadline by more than a slack
(:func:`slack_s`: 5 ms, or a tenth of the timeout if that is less): a read then ends at
most that slack after the deadline, or wakes early and the loop reads again.
"""
from __future__ import annotations

import time

SLACK_S = 0.005


def slack_s(timeout: float) -> float:
    """How far a blocking read may end past the deadline of a ``timeout`` second exchange."""
    return min(SLACK_S, timeout / 10.0)


def read_line(ser, buf: bytearray, end: bytes, deadline: float, slack: float) -> bytes | None:
    """The next line ended by the byte ``end`` from ``buf`` topped up from ``ser``, without
    its ``end``; None when the deadline (``time.monotonic()``) passes first.

    Bytes after the line stay in ``buf``. pyserial's SerialException / OSError propagate
    (the caller names the device)."""
    while True:
        i = buf.find(end)
        if i >= 0:
            line = bytes(buf[:i])
            del buf[:i + 1]
            return line
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return None
        waiting = ser.in_waiting
        if not waiting:             # block for the first byte, at most until about the deadline
            t = ser.timeout
            if t is None or not remaining - slack <= t <= remaining + slack:
                ser.timeout = remaining
        buf += ser.read(waiting or 1)
