"""The serial drivers' reading rule (Zaber ASCII, ELCOMAT): what is waiting, up to a deadline.

Both drivers read a reply the same way, in a loop inlined in their exchange (the polling
path: one Python call less per request; keep the two alike): take every byte already
waiting (``in_waiting``), or block for the first one, into a buffer the driver keeps, until
the line's end is in it; bytes after it (the start of the next line) stay in the buffer.
The exchange's deadline (``time.monotonic()``) is checked before each read.

The port's ``timeout`` bounds each blocking read. Setting it is not free: pyserial
reconfigures a POSIX port (``tcgetattr``/``tcsetattr`` and more) on every assignment, which
on a fast link cost the drivers a tenth of their rate when it was done before every read.
So it is set only when it is off the time left to the deadline by more than a slack
(:func:`slack_s`: 5 ms, or a tenth of the timeout if that is less): a read then ends at
most that slack after the deadline, or wakes early and the loop reads again. The driver
compares with the value it last set (``_port_timeout``, the open timeout at first), not
with ``ser.timeout`` (a Python property call on each read): it alone sets the timeout.
"""
from __future__ import annotations

SLACK_S = 0.005


def slack_s(timeout: float) -> float:
    """How far a blocking read may end past the deadline of a ``timeout`` second exchange."""
    return min(SLACK_S, timeout / 10.0)
