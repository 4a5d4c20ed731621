"""The rig's side of the bus: every frame's wire time charged on the plant's clock, once per
frame however many emulated nodes hear it, and the producer thread that sends heartbeats and
event-timer TPDOs when the rig's clock crosses their due time.

Wire time (``timebase.wire.can_frame_s``, the frame's actual stuff bits): each frame the rig
receives (charged before any node handles it) and each frame it sends (charged before it goes
out, so an answer arrives at the time it finished on the wire). The link's ``latency_s`` is
charged once per transaction: on each request a master sends to the rig (NMT command, SYNC,
an SDO request or an RPDO to an emulated node), never on the answers (SDO responses, the
TPDOs a SYNC triggers) nor on what a node produces by itself (heartbeats, event-timer TPDOs,
EMCY). The rig is one ``canopen.Network`` for all its nodes, so a frame is charged once.

An RPDO (the default COB-IDs 0x200..0x500 + node id of the rig's nodes) has no answer, so
nobody waits for it and the rig does not move the clock for it: it is put on the bus's
timeline instead, sent at the rig-clock time the frame carries (``msg.timestamp``: the
drivers stamp what they send with the rig's clock, and python-can's virtual bus keeps it
with ``preserve_timestamps``) plus ``latency_s``, after the frame before it has left the
wire, and it reaches the nodes when its wire time has passed: that time is the timestamp the
nodes' handlers get, and the drives act at it (``Plant.at``) however late or early this
thread runs. A stamp later than the rig's clock cannot be a send time on it (python-can's
virtual bus stamps the wall clock unless told otherwise; slcan has no stamps): such a frame
is taken as sent when it is received. A frame the rig is charged for waits, first, until the
bus's timeline is free (a request sent right behind RPDOs queues behind them).
"""
from __future__ import annotations

import logging
import threading
import time
from typing import Any, Callable, Iterable, cast

import can
import canopen

from timebase.clock import RealClock
from timebase.wire import can_frame_s

log = logging.getLogger("fakes.canopen")

# The driver's defaults (drivers/params.py CanopenParams: bitrate 1 Mbit/s; a link's latency_s
# 0 unless measured), duplicated here because fakes import no driver.
DEFAULT_BITRATE = 1_000_000
DEFAULT_LATENCY_S = 0.0


class WireNetwork(canopen.Network):
    """A ``canopen.Network`` that charges each frame's wire time on ``clock``.

    ``is_request(can_id)`` says whether a received frame starts a transaction (its latency);
    ``is_unanswered(can_id)`` whether it is one nobody waits for (an RPDO: put on the bus's
    timeline at its send time, not charged; see the module docstring). ``busy_until`` is the
    rig-clock time the last such frame leaves the wire.
    """

    stamps_arrival = True   # the nodes' handlers get each frame's arrival time on the rig clock


    def __init__(self, bus: can.BusABC | None, clock, bitrate: float = DEFAULT_BITRATE,
                 latency_s: float = DEFAULT_LATENCY_S,
                 is_request: Callable[[int], bool] = lambda can_id: False,
                 is_unanswered: Callable[[int], bool] = lambda can_id: False):
        super().__init__(bus)
        if not bitrate > 0:
            raise ValueError(f"CANopen rig: bitrate must be > 0 bit/s, got {bitrate!r}")
        if not latency_s >= 0:
            raise ValueError(f"CANopen rig: latency_s must be >= 0 s, got {latency_s!r}")
        self.clock = clock
        self.bitrate = float(bitrate)
        self.latency_s = float(latency_s)
        self.is_request = is_request
        self.is_unanswered = is_unanswered
        self.frames_charged = 0
        self.busy_until = float("-inf")
        self._timeline = threading.Lock()
        self.in_hand = 0        # frames taken off the bus and not yet handled by every listener
        # before canopen's own listener: charge first; after it: the frame is handled
        self.listeners.insert(0, cast(Any, _Charger(self)))
        self.listeners.append(cast(Any, _Handled(self)))

    def charge(self, can_id: int, data: bytes, remote: bool = False, request: bool = False) -> float:
        """Move the clock on by the frame's wire time (and, first, ``latency_s`` for a
        request); a frame that would start while the bus's timeline is still busy starts when
        it is free. Returns the time it finished on the wire."""
        w = can_frame_s(can_id, bytes(data), self.bitrate, rtr=remote)
        lead = self.latency_s if request else 0.0
        with self._timeline:
            behind = self.busy_until - self.clock.now()
            self.clock.sleep(w + behind if behind > lead else w + lead)
            self.frames_charged += 1
            return self.clock.now()

    def schedule(self, can_id: int, data: bytes, sent: float) -> float:
        """Put a frame nobody waits for on the bus's timeline: sent at ``sent`` (rig clock,
        or now when ``sent`` is not a time on it), out after ``latency_s`` and after the frame
        before it; returns when it finished on the wire. The clock is not moved."""
        w = can_frame_s(can_id, bytes(data), self.bitrate)
        with self._timeline:
            now = self.clock.now()
            if not sent <= now:          # later than now, or NaN: not a send time on this clock
                sent = now
            start = max(sent + self.latency_s, self.busy_until)
            self.busy_until = end = start + w
            self.frames_charged += 1
            return end

    def send_message(self, can_id: int, data, remote: bool = False) -> None:
        data = bytes(data)
        if can_id < 0x800 and len(data) <= 8:
            self.charge(can_id, data, remote)
        super().send_message(can_id, data, remote)


class _Handled(can.Listener):
    """The last listener: the frame has been handled by the nodes (see ``WireNetwork.settled``)."""

    def __init__(self, network: WireNetwork):
        self.network = network

    def on_message_received(self, msg: can.Message) -> None:
        self.network.in_hand -= 1

    def stop(self) -> None:
        pass


def settled(network: WireNetwork, bus, limit_s: float = 2.0) -> None:
    """Return (real time, bounded) once every frame sent to the rig so far has been handled: the
    simulated clock's settler (timebase.clock ``settle``). A frame nobody answers (an RPDO) acts
    at its own time on the rig's clock (``Plant.at``), which only holds if no other emulator
    thread (the ELCOMAT's stream) reads the plant past that time first: the sender settles."""
    queue = getattr(bus, "queue", None)
    if queue is None:
        return
    end = time.monotonic() + limit_s
    quiet = 0
    while time.monotonic() < end:
        if queue.qsize() == 0 and network.in_hand <= 0:
            quiet += 1
            if quiet >= 2:      # twice, apart: not caught between a recv and its first listener
                return
        else:
            quiet = 0
        time.sleep(0.0001)


class _Charger(can.Listener):
    """Charges every frame the rig's bus receives (remote frames too; error frames are not
    frames of the protocol and extended identifiers are not CANopen's), or puts it on the
    bus's timeline (an RPDO), and stamps it with the time it arrived on the rig's clock."""

    def __init__(self, network: WireNetwork):
        self.network = network

    def on_message_received(self, msg: can.Message) -> None:
        self.network.in_hand += 1
        if msg.is_error_frame or msg.is_extended_id or msg.dlc > 8:
            return
        try:
            net = self.network
            ident = msg.arbitration_id
            if not msg.is_remote_frame and net.is_unanswered(ident):
                msg.timestamp = net.schedule(ident, bytes(msg.data), msg.timestamp)
            else:
                msg.timestamp = net.charge(ident, bytes(msg.data), msg.is_remote_frame,
                                           request=not msg.is_remote_frame and net.is_request(ident))
        except Exception:  # noqa: BLE001 - a raising listener would kill the Notifier
            log.exception("CANopen rig: charging wire time failed")

    def stop(self) -> None:
        pass


class Producer:
    """One thread for the rig: asks each slave ``produce(now) -> next due time | None`` and
    sleeps until the earliest. On a :class:`RealClock` it sleeps until that time; on any
    other clock (a SimClock moves only when someone sleeps on it) it looks again every
    ``poll_s`` (5 ms) of wall time while something is due, and not at all while nothing is.
    ``poke()`` makes it look at once (a configuration changed); ``close()`` joins it.
    """

    def __init__(self, clock, slaves: Iterable, poll_s: float = 0.005):
        self.clock = clock
        self.slaves = list(slaves)
        self.poll_s = poll_s
        self._wake = threading.Event()
        self._closed = False
        self._dirty = True
        self._thread = threading.Thread(target=self._run, name="canopen-producer", daemon=True)
        self._thread.start()

    def poke(self) -> None:
        self._dirty = True
        self._wake.set()

    def _run(self) -> None:
        real = isinstance(self.clock, RealClock)
        due: float | None = None
        while not self._closed:
            self._wake.clear()
            if self._dirty or (due is not None and self.clock.now() >= due):
                self._dirty = False
                due = self._produce()   # only when something is due: a look is one now()
            if self._closed:
                return
            if due is None:
                self._wake.wait()
            elif real:
                self._wake.wait(min(max(due - self.clock.now(), 0.0), 1.0))
            elif not self._wake.is_set():
                time.sleep(self.poll_s)   # cheaper than Event.wait's timed lock

    def _produce(self) -> float | None:
        due = None
        for slave in self.slaves:
            try:
                nxt = slave.produce(self.clock.now())
            except Exception:  # noqa: BLE001 - logged; the other slaves keep producing
                log.exception("CANopen rig: producer of node %s failed", slave.node_id)
                nxt = None
            if nxt is not None and (due is None or nxt < due):
                due = nxt
        return due

    def close(self) -> None:
        self._closed = True
        self._wake.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
