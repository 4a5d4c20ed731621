"""The small interfaces the bench drives: an axis, an encoder, a truth sensor.

Positions are integers in (micro)steps, encoder values integers in counts, truth-sensor
angles floats in radians; every reading carries the clock time at which it was taken.
Implementations own their transport, timeouts and retries; ``close()`` stops a moving
motor before it releases the port. All of them are context managers.
"""
from __future__ import annotations

import abc
import collections
import math
from typing import Any, NamedTuple, Protocol, Sequence, cast

RETRY_NOTES_MAX = 1000  # notes kept per link between two drains (older ones are counted only)


class AxisStatus(NamedTuple):
    """Snapshot of one axis: position in steps, flags, and the time it was read (s)."""

    position: int
    moving: bool
    enabled: bool
    homed: bool
    fault: str | None
    t: float


class EncoderReading(NamedTuple):
    """An encoder value in counts, read at clock time ``t`` (s)."""

    counts: int
    t: float


class TruthReading(NamedTuple):
    """Two angles in radians measured by the truth sensor, at clock time ``t`` (s)."""

    x: float
    y: float
    t: float


class _Device(abc.ABC):
    name: str = "device"

    def close(self) -> None:  # pragma: no cover - overridden where there is a resource
        """Release the device; axes stop their motor first."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class Axis(_Device):
    """One stepper axis. Positions are absolute, in steps of the drive's resolution."""

    @abc.abstractmethod
    def enable(self) -> None:
        """Energise the motor and make the axis ready to move."""

    @abc.abstractmethod
    def disable(self) -> None:
        """De-energise the motor (after stopping it)."""

    @abc.abstractmethod
    def home(self) -> None:
        """Start homing; the position reads 0 when it is done (poll ``status().moving``)."""

    #: True where the device can run a move at a set cruise speed (``move_to(steps, speed)``)
    supports_speed: bool = False
    #: why not, where it cannot (the message of the error ``move_to(..., speed=x)`` raises)
    speed_unsupported_reason: str = "the driver has no speed command"

    @abc.abstractmethod
    def move_to(self, steps: int, speed: float | None = None) -> None:
        """Start a move to the absolute position ``steps``; returns without waiting.

        ``speed``: the move's cruise speed in (micro)steps/s, > 0 and at most the device's
        maximum; None is the axis's configured maximum speed. The acceleration is the axis's
        usual one. Sent while the axis moves, the new target and speed take effect at once,
        from the current velocity (no stop in between). Where ``supports_speed`` is False a
        speed raises :class:`~drivers.errors.UnsupportedCommand`. The drive runs
        :meth:`quantize_speed` of the request, not the request itself."""

    def quantize_speed(self, speed: float) -> float:
        """The cruise speed (steps/s) the device really runs for a request of ``speed``: the
        request rounded to the resolution of the device's speed units. Bad speeds raise
        ConfigurationError, a device without a speed command UnsupportedCommand."""
        raise self.unsupported_speed()

    @classmethod
    def speed_for(cls, cfg: dict, speed: float, *, name: str) -> float:
        """:meth:`quantize_speed` without an open device, from the rig's params ``cfg`` of a
        device named ``name`` (a profile, where the driver has one): the resolution and the
        bounds known from the configuration; a bound only the device holds (CiA 402 0x607F)
        is checked by ``quantize_speed`` alone."""
        from drivers.errors import UnsupportedCommand
        raise UnsupportedCommand(name, f"cannot move at a set speed: {cls.speed_unsupported_reason}",
                                 "move_to speed")

    def unsupported_speed(self):
        """The error of a move at a set speed on this axis, which cannot do one."""
        from drivers.errors import UnsupportedCommand
        return UnsupportedCommand(self.name, f"cannot move at a set speed: {self.speed_unsupported_reason}",
                                  "move_to speed")

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop the motor now (decelerate at the drive's stop rate)."""

    @abc.abstractmethod
    def status(self) -> AxisStatus:
        """Read position and flags in one exchange where the protocol allows."""

    def position(self) -> int:
        """Commanded position in steps."""
        return self.status().position


class Encoder(_Device):
    """An absolute or incremental encoder."""

    @abc.abstractmethod
    def read(self) -> EncoderReading:
        """Read the encoder value in counts."""


class TruthSensor(_Device):
    """An optical truth sensor giving two angles (autocollimator, PSD on a target).

    ``streams``: True if the sensor has a continuous output the bench can sample during a
    sweep (:meth:`start_stream`, :meth:`read_stream`, :meth:`stop_stream`); a sensor without
    one keeps the default False, and those three methods raise NotImplementedError."""

    streams: bool = False
    #: True if the sensor can split a reading (:meth:`begin_read`, :meth:`end_read`): the
    #: command sent at a chosen instant, the answer collected later, while other devices
    #: are read on their own lines
    splits: bool = False

    @abc.abstractmethod
    def read(self) -> TruthReading:
        """Read both angles (radians)."""

    def begin_read(self, at: float | None = None) -> None:
        """Start one reading when the rig clock reaches ``at`` (now if None or past): the
        sensor measures then; :meth:`end_read` collects it."""
        raise NotImplementedError(f"{self.name}: this truth sensor cannot split a reading "
                                  "(splits is False)")

    def end_read(self) -> TruthReading:
        """The reading :meth:`begin_read` started, stamped with the instant it measured."""
        raise NotImplementedError(f"{self.name}: this truth sensor cannot split a reading "
                                  "(splits is False)")

    def abandon_read(self) -> None:
        """Drop a reading :meth:`begin_read` started and :meth:`end_read` will not collect."""

    def start_stream(self) -> None:
        """Start the continuous output."""
        raise NotImplementedError(f"{self.name}: this truth sensor has no continuous output "
                                  "(streams is False)")

    def read_stream(self) -> list[TruthReading]:
        """Every measurement received since the last call, in order, each at the clock time
        the sensor sampled it; returns at once with what has arrived."""
        raise NotImplementedError(f"{self.name}: this truth sensor has no continuous output "
                                  "(streams is False)")

    def stop_stream(self) -> None:
        """End the continuous output; single reads work again afterwards."""
        raise NotImplementedError(f"{self.name}: this truth sensor has no continuous output "
                                  "(streams is False)")


# The records are named tuples: immutable (no attribute can be set or added), compared and
# hashed by value, built in a fraction of a frozen dataclass's time (the polling paths make
# one per axis and reading). Constructors for those paths, without the generated __new__'s
# Python frame: the same objects.
_tuple_new = tuple.__new__


def make_status(position: int, moving: bool, enabled: bool, homed: bool, fault: str | None,
                t: float) -> AxisStatus:
    """``AxisStatus(position, moving, enabled, homed, fault, t)``, built faster."""
    return _tuple_new(AxisStatus, (position, moving, enabled, homed, fault, t))


def make_truth(x: float, y: float, t: float) -> TruthReading:
    """``TruthReading(x, y, t)``, built faster."""
    return _tuple_new(TruthReading, (x, y, t))


def check_speed(device: str, speed, vmax: float, where: str = "move_to speed") -> float:
    """``speed`` (steps/s) as a float if it is a finite number in (0, ``vmax``]; else the
    one-line ConfigurationError naming ``device`` and ``where``."""
    from drivers.errors import ConfigurationError
    if isinstance(speed, bool) or not isinstance(speed, (int, float)):
        raise ConfigurationError(device, f"speed must be a number of steps/s, got {speed!r}", where)
    v = float(speed)
    if not math.isfinite(v) or v <= 0.0:
        raise ConfigurationError(device, f"speed must be a finite number > 0 steps/s, got {speed!r}", where)
    if v > vmax:
        raise ConfigurationError(device, f"speed {v:g} steps/s is above the device's maximum "
                                 f"{vmax:g} steps/s", where)
    return v


class BatchedReads(abc.ABC):
    """A link that reads several of its devices in one transaction where its protocol allows
    (one ``get pos`` per Zaber device, one Modbus read per unit, one CANopen SYNC for a bus).

    Links declare it by subclassing; :func:`axis_statuses` and :func:`read_encoders` hand a
    batch to the link its devices share (``device.link``) when that link is a BatchedReads,
    and read each device in turn otherwise. Each method returns one result per device, in
    order, exactly what the devices' own ``status()`` / ``read()`` would have returned.
    """

    @abc.abstractmethod
    def axis_statuses(self, axes: Sequence[Axis]) -> list[AxisStatus]:
        """The status of each of ``axes`` (all on this link)."""

    @abc.abstractmethod
    def read_encoders(self, encoders: Sequence[Encoder]) -> list[EncoderReading]:
        """The reading of each of ``encoders`` (all on this link)."""


class BatchedMoves(abc.ABC):
    """A link that starts several of its axes' moves together and confirms them in one
    transaction where its protocol allows (CANopen: each set-point by RPDO, then one SYNC
    whose TPDOs show every drive's set-point acknowledge). :func:`move_axes` hands the batch
    to the link the axes share when it is a BatchedMoves, and calls each ``move_to`` in turn
    otherwise; either way every move has been taken by its drive when it returns.

    A link whose batch cannot carry speeds sets ``batches_speeds = False``: a batch with a
    speed is then left to each ``move_to`` in turn."""

    batches_speeds: bool = True

    @abc.abstractmethod
    def move_axes(self, axes: Sequence[Axis], targets: Sequence[int],
                  speeds: Sequence[float | None] | None = None) -> None:
        """Start the move of each of ``axes`` (all on this link) to its target (steps), at
        its speed (steps/s; None, or no ``speeds``, the axis's maximum)."""


def move_axes(axes: Sequence[Axis], targets: Sequence[int],
              speeds: Sequence[float | None] | None = None) -> bool:
    """Start each axis's move to its target, at its speed (``speeds``: steps/s per axis, None
    entries the axis's maximum; see :meth:`Axis.move_to`): in one batch where their link can
    (:class:`BatchedMoves`; returns True), else each ``move_to(target, speed)`` in turn by
    the caller (returns False, nothing sent: the caller times each command)."""
    if speeds is not None and len(speeds) != len(axes):
        raise ValueError(f"move_axes: {len(axes)} axes but {len(speeds)} speeds")
    link = None
    if axes:
        try:
            link = cast("Sequence[_OnALink]", axes)[0].link
            if any(cast("_OnALink", a).link is not link for a in axes):
                link = None
        except AttributeError:
            link = None
    if link is None or not issubclass(type(link), BatchedMoves):
        return False
    if speeds is not None and any(v is not None for v in speeds):
        if not link.batches_speeds:
            return False
        link.move_axes(axes, targets, speeds)
    else:
        link.move_axes(axes, targets)
    return True


class _OnALink(Protocol):
    """A device on a shared link (``device.link``), duck-typed: Axis and Encoder do not declare
    one, and one without it raises AttributeError where its ``.link`` is read."""

    link: Any       # any link kind (Zaber, Modbus, CANopen, a fake's); BatchedReads or not


_BATCHED: dict[type, bool] = {}   # link class -> is it a BatchedReads (isinstance on an ABC
                                  # costs a third of a microsecond: once per class, not per poll)


def _batches(link) -> bool:
    """True if ``link`` is a :class:`BatchedReads` (its class asked once)."""
    cls = type(link)
    ok = _BATCHED.get(cls)
    if ok is None:
        ok = _BATCHED[cls] = issubclass(cls, BatchedReads)
    return ok


def _shared_link(devices: Sequence[_OnALink]) -> Any:
    """The link every one of ``devices`` has (``device.link``), if it is a BatchedReads; else None."""
    try:                # attribute reads rather than getattr() calls: this is each frame's poll
        link = devices[0].link
        for d in devices:
            if d.link is not link:
                return None
    except AttributeError:
        return None
    return link if _batches(link) else None


def read_encoders(encoders: Sequence[Encoder]) -> list[EncoderReading]:
    """Read several encoders, in one transaction where their link can batch them
    (:class:`BatchedReads`); otherwise each is read in turn."""
    if encoders:
        link = _shared_link(cast("Sequence[_OnALink]", encoders))   # None if they lack one
        if link is not None:
            out = link.read_encoders(encoders)
            return out if type(out) is list else list(out)
    return [e.read() for e in encoders]


def axis_statuses(axes: Sequence[Axis]) -> list[AxisStatus]:
    """Read several axes' status, in one transaction where their link can batch them
    (:class:`BatchedReads`); otherwise each is read in turn."""
    if axes:
        linked = cast("Sequence[_OnALink]", axes)   # or AttributeError, caught below
        try:            # _shared_link, inlined: this is each frame's poll
            link = linked[0].link
            for a in linked:
                if a.link is not link:
                    link = None
                    break
        except AttributeError:
            link = None
        if link is not None and (_BATCHED.get(type(link)) or _batches(link)):
            out = link.axis_statuses(axes)
            return out if type(out) is list else list(out)   # a new list: as it is
    return [a.status() for a in axes]


def note_retry(owner, error) -> None:
    """Record that ``owner`` (a driver or its shared link) re-sent a request after ``error``
    (a DeviceError or its text), so that the bench can log every absorbed fault."""
    notes = getattr(owner, "retry_notes", None)
    if notes is None:
        notes = owner.retry_notes = collections.deque(maxlen=RETRY_NOTES_MAX)
        owner.retry_notes_dropped = 0
    if len(notes) == notes.maxlen:
        owner.retry_notes_dropped = getattr(owner, "retry_notes_dropped", 0) + 1
    notes.append(str(error))


def drain_retries(devices) -> list[str]:
    """Retry notes recorded (by ``note_retry``) since the last call on ``devices`` and on
    their links, each owner once, oldest first; empty when nothing was retried."""
    out: list[str] = []
    seen: set[int] = set()
    for dev in devices:
        for owner in (dev, getattr(dev, "link", None)):
            if owner is None or id(owner) in seen:
                continue
            seen.add(id(owner))
            notes = getattr(owner, "retry_notes", None)
            if not notes:
                continue
            dropped = getattr(owner, "retry_notes_dropped", 0)
            if dropped:
                out.append(f"{dropped} more retries not kept (note buffer full)")
                owner.retry_notes_dropped = 0
            while notes:
                out.append(notes.popleft())
    return out


def link_requests(devices) -> dict[str, int | None]:
    """Requests sent so far on each link the ``devices`` use: ``{link name: count}``.

    The count is the link's own ``transactions`` (:class:`drivers.link.Link`), taken where
    each request is written (a request and its replies being one bus transaction, a retry
    another; on CAN an SDO request or a SYNC cycle). A device whose link keeps no such count
    is listed with None. Each link once, however many devices share it."""
    out: dict[str, int | None] = {}
    seen: set[int] = set()
    for dev in devices:
        link = getattr(dev, "link", None)
        owner = dev if link is None else link
        if id(owner) in seen:
            continue
        seen.add(id(owner))
        n = getattr(owner, "transactions", None)
        name = str(getattr(owner, "name", None) or getattr(owner, "port", None) or type(owner).__name__)
        if name in out:
            name = f"{name} #{len(out)}"
        out[name] = n if isinstance(n, int) else None
    return out
