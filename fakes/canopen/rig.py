"""Every CANopen slave of the simulated rig on one bus, and the slcan PTY bridge that carries a
bus across processes."""
from __future__ import annotations

import errno
import logging
import os
import select
import threading
import tty
from typing import Callable

import can

from fakes.canopen.bus import DEFAULT_BITRATE, DEFAULT_LATENCY_S, Producer, WireNetwork, settled
from fakes.canopen.cia402 import Cia402Slave
from fakes.canopen.cia406 import Cia406Slave
from fakes.canopen.node import _Slave
from fakes.faults import FaultInjector

log = logging.getLogger("fakes.canopen")


class CanopenRig:
    """Every CANopen slave of the simulated rig on one bus (one ``canopen.Network``).

    ``drives`` and ``encoders`` map plant roles ("ns", "ew") to node ids; ``faults`` maps a
    node id to its FaultInjector. Give ``bus`` (any ``can.BusABC``, closed by :meth:`close`)
    or ``interface``/``channel`` (e.g. ``virtual``/``scanbench``). Every frame costs its wire
    time at ``bitrate`` on ``clock`` (the plant's unless given), each transaction the link's
    ``latency_s`` once; an RPDO acts when it has reached its node on the bus's timeline, from
    the send time it carries (:mod:`fakes.canopen.bus`); heartbeats and event-timer TPDOs are
    produced on that clock by one thread, joined by :meth:`close`. ``eds`` maps a node id to
    an EDS of its own (default: the profile's file in ``devicedata/eds``).
    """

    def __init__(self, plant, *, bus: can.BusABC | None = None, interface: str = "virtual",
                 channel: str = "scanbench", bitrate: int = DEFAULT_BITRATE,
                 latency_s: float = DEFAULT_LATENCY_S, clock=None,
                 drives: dict[str, int] | None = None, encoders: dict[str, int] | None = None,
                 faults: dict[int, FaultInjector] | None = None,
                 eds: dict[int, str | os.PathLike] | None = None, **bus_kwargs):
        self.plant = plant
        self.clock = clock if clock is not None else plant.clock
        drives = {"ns": 1, "ew": 2} if drives is None else drives
        encoders = {"ns": 11, "ew": 12} if encoders is None else encoders
        faults = faults or {}
        ids = set(drives.values()) | set(encoders.values())
        rpdos = {base + n for n in ids for base in (0x200, 0x300, 0x400, 0x500)}
        requests = {0x000, 0x080} | rpdos | {0x600 + n for n in ids}
        self.producer: Producer | None = None
        self.slaves: dict[int, _Slave] = {}
        if bus is not None and not (bitrate > 0 and latency_s >= 0):
            bus.shutdown()   # the rig owns the bus it was given, even when it refuses to start
        self.network = WireNetwork(bus, self.clock, bitrate, latency_s, requests.__contains__,
                                   rpdos.__contains__)
        self.network.NOTIFIER_CYCLE = 0.05  # bounds how long close() waits for the Notifier
        # before any slave's own SYNC handler: every node samples its synchronous TPDOs at the
        # SYNC's receipt, before the first of them is sent (CiA 301 §7.2.2.2; _Slave.latch_sync)
        self.network.subscribe(0x80, self._latch_sync)
        try:
            own = eds or {}
            for role, node_id in drives.items():
                self.slaves[node_id] = Cia402Slave(self.network, node_id, plant, role, faults.get(node_id),
                                                   **({"eds": own[node_id]} if node_id in own else {}))
            for role, node_id in encoders.items():
                self.slaves[node_id] = Cia406Slave(self.network, node_id, plant, role, faults.get(node_id),
                                                   **({"eds": own[node_id]} if node_id in own else {}))
            if bus is None:
                self.network.connect(interface=interface, channel=channel, bitrate=bitrate, **bus_kwargs)
            else:
                self.network.connect()
            add = getattr(self.clock, "add_settler", None)
            if add is not None and getattr(self.network.bus, "queue", None) is not None:
                self._settler: Callable[[], None] | None = \
                    lambda: settled(self.network, self.network.bus)
                add(self._settler)
            self.producer = Producer(self.clock, self.slaves.values())
            for slave in self.slaves.values():
                slave.producer = self.producer
                slave.boot()
        except BaseException:
            self.close()
            raise
        self.drives = {role: self.slaves[n] for role, n in drives.items()}
        self.encoders = {role: self.slaves[n] for role, n in encoders.items()}

    def _latch_sync(self, can_id, data, timestamp) -> None:
        for slave in list(self.slaves.values()):
            try:
                slave.latch_sync(data)
            except Exception:  # noqa: BLE001 - a raising listener would kill the Notifier
                log.exception("CANopen rig: node %s: SYNC latch failed", slave.node_id)

    def __getitem__(self, node_id: int) -> _Slave:
        return self.slaves[node_id]

    def close(self) -> None:
        """Stop the producer thread, every slave, the Notifier thread and the bus."""
        remove = getattr(self.clock, "remove_settler", None)
        if remove is not None and getattr(self, "_settler", None) is not None:
            remove(self._settler)
            self._settler = None
        if self.producer is not None:
            self.producer.close()
            self.producer = None
        for slave in self.slaves.values():
            slave.close()
        net = self.network
        if net.bus is not None or net.notifier is not None:
            if net.notifier is not None:
                net.notifier.stop(net.NOTIFIER_SHUTDOWN_TIMEOUT)
                net.notifier = None
            if net.bus is not None:
                net.bus.shutdown()
                net.bus = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class SlcanPtyBridge:
    """Two PTYs joined back to back (like a null-modem cable), for python-can's ``slcan``.

    Each side opens ``can.Bus(interface="slcan", channel=path, sleep_after_open=0)`` on its
    own path (``a`` for the emulator, ``b`` for the driver); the bridge copies bytes between
    the PTY masters in one thread. The slcan adapter commands each side sends on open
    (``C``, ``S8``, ``O``) reach the other side as lines python-can's slcan reader ignores.
    """

    def __init__(self):
        self._fds: list[int] = []
        try:
            self._ma, sa = os.openpty()
            self._fds += [self._ma, sa]
            self._mb, sb = os.openpty()
            self._fds += [self._mb, sb]
            for fd in (sa, sb):
                tty.setraw(fd)  # no echo, no line discipline before a client configures it
            self.a, self.b = os.ttyname(sa), os.ttyname(sb)
            self._stop_r, self._stop_w = os.pipe()
            self._fds += [self._stop_r, self._stop_w]
        except BaseException:
            self._close_fds()
            raise
        self._thread = threading.Thread(target=self._run, name="slcan-pty-bridge", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        peer = {self._ma: self._mb, self._mb: self._ma}
        while True:
            try:
                ready, _, _ = select.select([self._ma, self._mb, self._stop_r], [], [], 1.0)
            except (OSError, ValueError):
                return
            if self._stop_r in ready:
                return
            for fd in ready:
                try:
                    chunk = os.read(fd, 4096)
                except OSError as exc:
                    if exc.errno in (errno.EIO, errno.EAGAIN):
                        continue
                    return
                if chunk:
                    try:
                        os.write(peer[fd], chunk)
                    except OSError:
                        pass

    def _close_fds(self) -> None:
        for fd in self._fds:
            try:
                os.close(fd)
            except OSError:
                pass
        self._fds = []

    def close(self) -> None:
        if self._fds:
            os.write(self._stop_w, b"x")
            self._thread.join(timeout=5.0)
            self._close_fds()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
