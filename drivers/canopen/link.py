"""CiA 301 on one CAN bus: one python-can bus, one ``canopen.Network`` and its Notifier thread,
shared by every node on it (:class:`CanLink`, a :class:`~drivers.link.Link`), with SYNC cycles
and the TPDOs they trigger, frames nobody asked for counted, and the trace hook: every frame
sent (through the network) and received (a Notifier listener) goes to the link's tracers.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass

import can
import canopen

from drivers.base import AxisStatus, BatchedMoves, BatchedReads, EncoderReading
from drivers.errors import ConfigurationError, DeviceDisconnected, DeviceTimeout, PortUnavailable
from drivers.link import SAFE, Link, attempt
from timebase.wire import can_frame_s

CAN_TRACE_FORMATS = (".asc", ".blf", ".csv", ".log")    # can.Logger's, by the file's extension

log = logging.getLogger(__name__)

_NOTHING: frozenset = frozenset()


class _FrameCounter(can.Listener):
    """Counts frames whose identifier no subscriber of the network asked for (never raises)."""

    def __init__(self, link: "CanLink"):
        self.link = link

    def on_message_received(self, msg: can.Message) -> None:
        try:
            link = self.link
            link.bytes_received += len(msg.data)
            if not msg.is_error_frame:
                link.count_frame(msg.arbitration_id, msg.data, msg.is_remote_frame)
            if link.tracers:
                link.emit("rx", msg.data, msg.arbitration_id)
            if msg.is_error_frame:
                self.link._count("error_frames")
            elif msg.arbitration_id not in self.link.network.subscribers:
                self.link._count("unexpected")
        except Exception:  # noqa: BLE001 - a raising listener would kill the Notifier
            log.exception("CAN frame counter failed")

    def stop(self) -> None:
        pass


class _TracedNetwork(canopen.Network):
    """The canopen network of a link: every frame it sends is counted and traced on the way
    out, stamped with the rig clock's time (``can.Message.timestamp``: what a receiver on a
    virtual bus opened with ``preserve_timestamps`` sees as its send time; real interfaces
    ignore a sent frame's timestamp) and put on the link's wire timeline
    (:meth:`CanLink.wire_free_at`)."""

    def __init__(self, link: "CanLink"):
        super().__init__()
        self._link = link

    def send_message(self, can_id: int, data, remote: bool = False) -> None:
        link = self._link
        data = bytes(data)
        link.bytes_sent += len(data)
        cost = link.count_frame(can_id, data, remote)
        if link.tracers:
            link.emit("tx", data, can_id)
        if not self.bus:
            raise RuntimeError("Not connected to CAN bus")
        now = link.clock.now()
        # as canopen's Network.send_message, with the send time on the rig's clock
        msg = can.Message(timestamp=now, is_extended_id=can_id > 0x7FF, arbitration_id=can_id,
                          data=data, is_remote_frame=remote)
        with self.send_lock:
            link.on_wire(now, cost)
            self.bus.send(msg)
        self.check()


class CanTraceWriter:
    """A tracer writing a CAN link's frames through python-can's own logger (``can.Logger``:
    the format by the file's extension, .asc, .blf, .csv or .log), each frame stamped with
    the rig clock; ``stop()`` finishes the file (python-can's logs are incomplete until then).
    Frames come from two threads (sent: the caller's; received: the Notifier's): one lock."""

    def __init__(self, path: str, link_name: str):
        if not path.lower().endswith(CAN_TRACE_FORMATS):
            raise OSError(f"not a python-can log format ({', '.join(CAN_TRACE_FORMATS)})")
        self.path = path
        self._lock = threading.Lock()
        self._channel = link_name
        self._logger: can.io.generic.MessageWriter | None = can.Logger(path)

    def __call__(self, rec) -> None:
        msg = can.Message(timestamp=rec.t, arbitration_id=rec.ident or 0, is_extended_id=False,
                          data=rec.data, is_rx=rec.direction == "rx", channel=0)
        with self._lock:
            if self._logger is not None:
                self._logger.on_message_received(msg)

    def stop(self) -> None:
        with self._lock:
            logger, self._logger = self._logger, None
        if logger is not None:
            logger.stop()


@dataclass
class _Tpdo:
    cob_id: int
    length: int
    device: str
    where: str


class CanLink(Link, BatchedReads, BatchedMoves):
    """One CAN bus: one python-can bus, one ``canopen.Network``, shared by its nodes.

    ``stats`` counts what went past: ``sync`` cycles, ``sync_retries``, ``unexpected``
    identifiers, ``bad_length`` PDOs, ``emcy`` frames, ``sdo_retries``.
    """

    def __init__(self, interface: str, channel: str, bitrate: int, bus_kwargs: dict,
                 device: str | None = None, clock=None, latency_s: float = 0.0):
        Link.__init__(self, f"CAN {interface}:{channel}", clock, latency_s)
        self.bus_key = (interface, str(channel))
        self.bitrate = bitrate
        self._closed = False
        self._stats_lock = threading.Lock()
        self._cond = threading.Condition()
        self._sync_lock = threading.Lock()
        self._tpdos: dict[int, _Tpdo] = {}
        self._got: dict[int, bytes] = {}
        self._wanted: frozenset[int] = _NOTHING
        self._batches: dict[tuple, tuple] = {}
        self._frame_cost: dict[tuple, float] = {}   # (id, data, rtr) -> wire time (s)
        self._wire_free = float("-inf")    # rig clock: when the last frame sent is off the wire
        self.network = _TracedNetwork(self)
        # from a SYNC's send to its receipt, when every synchronous TPDO samples (CiA 301
        # §7.2.2.2): the link's latency (the adapter's, before the frame is on the bus) and
        # the SYNC frame's wire time (timebase.wire)
        self.sync_to_sample_s = self.latency_s + can_frame_s(self.network.sync.cob_id, b"", bitrate)
        self.network.NOTIFIER_CYCLE = 0.05  # bounds how long close() waits for the Notifier
        # canopen infers Network.listeners as list[MessageListener] (from its initial value);
        # can.Notifier, which it is handed to, takes any can.Listener
        self.network.listeners.append(_FrameCounter(self))  # type: ignore[arg-type]
        try:
            self.network.connect(interface=interface, channel=channel, bitrate=bitrate, **bus_kwargs)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise PortUnavailable(device or self.name, f"cannot open CAN bus {interface}:{channel}: {exc}",
                                  "interface/channel") from None

    @classmethod
    def shared(cls, params, device: str, clock=None) -> "CanLink":
        """The link for ``params``' interface/channel (a validated
        :class:`drivers.params.CanopenParams`), opened on first use, one more user
        (:meth:`drivers.link.Link.shared_by_key`); each user calls :meth:`release` once."""
        interface, channel = params.interface, params.channel or "can0"
        bitrate, latency_s = params.bitrate, params.latency_s
        bus_kwargs = dict(params.bus_options)
        if interface == "slcan":
            bus_kwargs.setdefault("sleep_after_open", 0)
        elif interface == "virtual":    # the frames carry their send time on the rig's clock
            bus_kwargs.setdefault("preserve_timestamps", True)

        def agree(link):
            if link.bitrate != bitrate:
                raise ConfigurationError(device, f"bus {interface}:{channel} is open at {link.bitrate} "
                                         f"bit/s, not {bitrate}", "bitrate")
            if link.latency_s != latency_s:
                raise ConfigurationError(device, f"bus {interface}:{channel} is open with latency_s "
                                         f"{link.latency_s:g}, not {latency_s:g}", "latency_s")

        return cls.shared_by_key((interface, channel),
                                 lambda: cls(interface, channel, bitrate, bus_kwargs, device, clock,
                                             latency_s), agree)

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Stop the Notifier thread and shut the bus down (the last user's release), then
        finish the trace file."""
        if self._closed:
            return
        self._closed = True
        try:
            self.network.disconnect()
        except Exception as exc:  # noqa: BLE001 - closing must finish
            log.warning("%s: disconnect: %s", self.name, exc)
        self.stop_trace()

    def count_frame(self, ident: int, data, rtr: bool = False) -> float:
        """Add one frame's wire time (timebase.wire.can_frame_s, its actual stuff bits; kept
        per identifier and data, as a poll sends the same frames over and over); returns it."""
        key = (ident, bytes(data), rtr)
        cost = self._frame_cost.get(key)
        if cost is None:
            if len(self._frame_cost) >= 4096:
                self._frame_cost.clear()
            try:
                cost = can_frame_s(ident, key[1], self.bitrate, rtr)
            except ValueError:      # an extended identifier: not counted (base frames only)
                cost = 0.0
            self._frame_cost[key] = cost
        with self._stats_lock:      # sent on the caller's thread, received on the Notifier's
            self.frame_s += cost
        return cost

    def on_wire(self, sent: float, cost: float) -> None:
        """A frame sent at ``sent`` (rig clock) taking ``cost`` s on the wire: it goes out after
        ``latency_s`` and after the frame before it (frames sent back to back queue)."""
        with self._stats_lock:
            self._wire_free = max(sent + self.latency_s, self._wire_free) + cost

    def wire_free_at(self) -> float:
        """When (rig clock) the last frame this link sent has left the wire."""
        return self._wire_free

    def wait_wire(self) -> None:
        """Wait on the rig's clock until the frames this link sent are off the wire: what
        nobody answers (an RPDO) has reached its node when this returns."""
        left = self._wire_free - self.clock.now()
        if left > 0:
            self.clock.sleep(left)
        settle = getattr(self.clock, "settle", None)   # a simulated clock: the emulator has
        if settle is not None:                         # acted on them (timebase.clock)
            settle()

    def trace_writer(self, path: str, device: str):
        return CanTraceWriter(path, self.name)

    def raise_if_dead(self, device: str, where: str) -> None:
        """DeviceDisconnected if the receive thread has stopped (the bus failed under it)."""
        notifier = self.network.notifier
        exc = notifier.exception if notifier is not None else None
        if exc is not None:
            raise DeviceDisconnected(device, f"CAN receive thread stopped: {exc!r}", where) from None

    def _count(self, what: str, n: int = 1) -> None:
        with self._stats_lock:
            self.stats[what] += n

    # -- PDOs ---------------------------------------------------------------------------------
    def register_tpdo(self, cob_id: int, length: int, device: str, where: str) -> None:
        if cob_id in self._tpdos and self._tpdos[cob_id].device != device:
            raise ConfigurationError(device, f"TPDO COB-ID 0x{cob_id:03X} already used by "
                                     f"{self._tpdos[cob_id].device}", where)
        self._tpdos[cob_id] = _Tpdo(cob_id, length, device, where)
        self.network.subscribe(cob_id, self._on_pdo)

    def unregister_tpdo(self, cob_id: int) -> None:
        if self._tpdos.pop(cob_id, None) is not None:
            try:
                self.network.unsubscribe(cob_id, self._on_pdo)
            except (KeyError, ValueError):
                pass

    def _on_pdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        try:
            spec = self._tpdos.get(can_id)
            if spec is None:
                return
            if len(data) != spec.length:
                self._count("bad_length")
                return
            with self._cond:
                self._got[can_id] = bytes(data)
                if self._wanted and self._wanted.issubset(self._got):
                    self._cond.notify_all()
        except Exception:  # noqa: BLE001 - keep the Notifier alive
            log.exception("PDO handler failed")

    def sync(self, cob_ids, timeout: float, retries: int, wanted: frozenset | None = None) -> dict[int, bytes]:
        """Send one SYNC and return the PDOs of ``cob_ids`` it triggered (repeated on loss);
        ``wanted`` is ``frozenset(cob_ids)`` when the caller has it at hand."""
        return self.sync_stamped(cob_ids, timeout, retries, wanted)[0]

    def sync_stamped(self, cob_ids, timeout: float, retries: int,
                     wanted: frozenset | None = None) -> tuple[dict[int, bytes], float]:
        """:meth:`sync`, and the rig-clock time the PDOs' data was sampled: the answered
        SYNC's send time plus :attr:`sync_to_sample_s` (a synchronous TPDO carries what its
        node sampled on receiving the SYNC, so every node on one SYNC shares that time)."""
        with self._sync_lock:
            if wanted is None:
                wanted = frozenset(cob_ids)
            cond = self._cond
            sent: list[float] = []
            now = self.clock.now

            def cycle() -> dict[int, bytes]:
                """One SYNC and the wanted PDOs it triggered; a missing PDO is a DeviceTimeout
                (ambiguous: sent again under the retry class ``safe``, a SYNC being a query)."""
                if sent:
                    self._count("sync_retries")
                sent.append(now())          # this SYNC's send time (the answered one stamps)
                with cond:
                    self._got = {}
                    self._wanted = wanted
                self.transactions += 1
                try:
                    self.network.sync.transmit()
                except Exception as exc:
                    spec = self._tpdos[cob_ids[0]]
                    self.raise_if_dead(spec.device, "SYNC 0x080")
                    if isinstance(exc, (can.CanError, RuntimeError, OSError)):
                        raise DeviceDisconnected(spec.device, f"cannot send SYNC: {exc}", "SYNC 0x080") from exc
                    raise
                self._count("sync")
                # real time: we wait for frames on the wire, not for the device; the PDO
                # handler notifies once, when the last wanted PDO is in
                deadline = time.monotonic() + timeout
                with cond:
                    while not wanted.issubset(self._got):
                        left = deadline - time.monotonic()
                        if left <= 0:
                            break
                        cond.wait(left)
                    # hand this cycle's dict over; PDOs after it land in a fresh one
                    got, self._got, self._wanted = self._got, {}, _NOTHING
                if wanted.issubset(got):
                    return got
                missing = [self._tpdos[c] for c in cob_ids if c not in got]
                if len(sent) <= retries:     # the text attempt() notes as it sends again
                    lost = ", ".join(m.device for m in missing)
                    raise DeviceTimeout("SYNC 0x080", f"no PDO from {lost} in {timeout:g} s; "
                                        "SYNC sent again")
                first = missing[0]
                raise DeviceTimeout(first.device, f"no PDO after SYNC ({retries + 1} tries, "
                                    f"{timeout:g} s each)", first.where)

            got = attempt(cycle, SAFE, attempts=retries + 1, owner=self, what="SYNC",
                          ambiguous=(DeviceTimeout,))
            return got, sent[-1] + self.sync_to_sample_s

    def _batch(self, devices) -> tuple:
        """(COB-IDs, the same as a frozenset, timeout, retries) of one SYNC cycle for
        ``devices``, kept per device set (timeouts and COB-IDs are fixed when a node opens)."""
        key = tuple(devices)
        b = self._batches.get(key)
        if b is None:
            if len(self._batches) > 64:
                self._batches.clear()
            cobs = tuple(d._cob for d in devices)
            b = self._batches[key] = (cobs, frozenset(cobs),
                                      max(d._pdo_timeout for d in devices),
                                      min(d._retries for d in devices))
        return b

    def axis_statuses(self, axes) -> list[AxisStatus]:
        """Status of every axis in one SYNC cycle (statusword + position from each TPDO1)."""
        if not isinstance(axes, (list, tuple)):
            axes = list(axes)
        for a in axes:
            if a._closed or a._feedback != "sync":
                break
        else:
            cobs, wanted, timeout, retries = self._batch(axes)
            got, t = self.sync_stamped(cobs, timeout, retries, wanted)
            return [a._status_from(got[a._cob], t) for a in axes]
        for a in axes:
            a._check_open(f"node {a.node_id} TPDO1 0x{a._cob:03X}")
        return [a.status() for a in axes]

    def move_axes(self, axes, targets, speeds=None) -> None:
        """Each drive's set-point by RPDO1 (target and controlword in one frame; event-driven,
        transmission type 255: it acts on receipt), and back when the last of them has left
        the wire on the rig's clock (:meth:`wait_wire`), so each drive has its set-point when
        the caller times the move from here. An RPDO has no answer: the next status (the
        caller's arrival poll) shows each set-point acknowledged (statusword bit 12), sends one
        not taken again (class ``verify``) and reports a refusal as the axis's fault."""
        axes = list(axes)
        for a in axes:
            a._check_open(a._where(0x607A))
        speeds = [None] * len(axes) if speeds is None else list(speeds)
        for a, v in zip(axes, speeds):
            if v is not None:
                a._speed_value(v)       # every speed checked before any set-point is sent
        if any(a._feedback != "sync" for a in axes):
            for a, t, v in zip(axes, targets, speeds):
                a.move_to(t, v)
            return
        for a, t, v in zip(axes, targets, speeds):
            a._start_setpoint(t, v)     # a changed speed: its RPDO2 before the set-point
        self.wait_wire()

    def read_encoders(self, encoders) -> list[EncoderReading]:
        """Every encoder's position value in one SYNC cycle (0x6004 from each TPDO1)."""
        encoders = list(encoders)
        for e in encoders:
            if e._closed:
                e._check_open(f"node {e.node_id} TPDO1 0x{e._cob:03X}")
            if e.last_emcy is not None:
                e._check_emcy()  # an alarm the batched path must not skip
        if any(e._feedback != "sync" for e in encoders):
            return [e.read() for e in encoders]
        cobs, wanted, timeout, retries = self._batch(encoders)
        got, t = self.sync_stamped(cobs, timeout, retries, wanted)
        return [e._reading_from(got[e._cob], t) for e in encoders]
