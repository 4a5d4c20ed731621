"""What a run publishes, and who listens (docs/architecture.md §1, "Running").

The engine publishes typed events on an :class:`EventBus`. Two kinds of subscriber:

* **writers** (the run-log writer) are called synchronously, in order, and what they raise
  propagates into the engine: frame N is committed before frame N+1 is commanded, and a log
  that cannot take a frame aborts the run. A writer never drops.
* **displays** (the progress line, the "run N" announcement, the pytest plugin's recorder,
  later the live view) must not block and must not stop the run: what one raises is caught,
  counted in :attr:`Display.dropped` and the display is detached with the reason kept; a
  display that drops updates itself (a bounded queue) counts them the same way.

Every event has ``t``, the rig clock's time when it happened (None when the clock could not
be read). Events that the run log records as rows of its ``events`` table carry the log's
``kind`` (``log_kind``), so the run log's file format is unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar

from bench.run.state import RunState


@dataclass(frozen=True, slots=True)
class Event:
    t: float | None

    log_kind: ClassVar[str | None] = None  # the run log's event kind, None: not an event row

    @property
    def message(self) -> str | None:
        return None


@dataclass(frozen=True, slots=True)
class RunStarted(Event):
    run_id: int
    scene: str
    planned: int
    logged_before: int  # frames the run had logged before this process (a resume)
    log_path: str
    resumed: bool


@dataclass(frozen=True, slots=True)
class StateChanged(Event):
    old: RunState
    new: RunState


@dataclass(frozen=True, slots=True)
class FrameMoved(Event):
    repeat: int
    index: int
    steps: tuple[int, int]  # (ns, ew) commanded steps
    t_moved: float


@dataclass(frozen=True, slots=True)
class FrameRead(Event):
    repeat: int
    index: int
    counts: tuple[int, int]  # (ns, ew) encoder counts
    truth: tuple[float, float] | None  # the truth sensor's (x, y) in rad, if the rig has one
    settled: bool


@dataclass(frozen=True, slots=True)
class FrameCompared(Event):
    """A frame measured and compared: what the run log commits (``record``, ``samples``)."""

    repeat: int
    index: int
    record: dict
    samples: list
    error_urad: float | None  # the judged pointing error (truth if present, else encoders)
    done: int                 # frames of the run logged once this one is
    planned: int


@dataclass(frozen=True, slots=True)
class RowSwept(Event):
    """A continuous-sweep row captured (:mod:`bench.run.flyscan`): its sample streams, which
    the run log commits (table ``sweep_rows``) before the row's frames. ``t_row0`` is the
    rig-clock time the row started (the trigger), ``enc``: (t, counts_ns, counts_ew, t_ns)
    arrays (``t`` the E/W encoder's sampling times, ``t_ns`` the N/S encoder's),
    ``truth``: (t, x, y) arrays (rad) or None."""

    repeat: int
    row: int
    t_row0: float
    rate: float           # optical rad/s
    direction: int
    ew0: float
    ns: float
    enc: tuple
    truth: tuple | None


@dataclass(frozen=True, slots=True)
class Logged(Event):
    """An event row of the run log (``kind`` is the log's): baseline, settle_timeout,
    lost_steps, rehome, resumed, calibration_forced, stop_failed, abort, error, close_failed."""

    kind: str
    text: str

    @property
    def message(self) -> str:
        return self.text


@dataclass(frozen=True, slots=True)
class Paused(Event):
    door: str  # "file" (the PAUSE file), or the door that paused (e.g. "plugin", "http")
    text: str  # the run log's text
    hint: str  # for the operator: how to resume or stop
    log_kind: ClassVar[str] = "pause"

    @property
    def message(self) -> str:
        return self.text


@dataclass(frozen=True, slots=True)
class Resumed(Event):
    door: str
    text: str
    log_kind: ClassVar[str] = "resume"

    @property
    def message(self) -> str:
        return self.text


@dataclass(frozen=True, slots=True)
class Fault(Event):
    """A device fault that aborts the run."""

    text: str
    log_kind: ClassVar[str] = "fault"

    @property
    def message(self) -> str:
        return self.text


@dataclass(frozen=True, slots=True)
class Retry(Event):
    """A request a driver re-sent (a fault it absorbed): the run goes on."""

    text: str
    log_kind: ClassVar[str] = "retry"

    @property
    def message(self) -> str:
        return self.text


@dataclass(frozen=True, slots=True)
class Warning(Event):  # noqa: A001 - the run log's kind; shadows the builtin only here
    """Something the operator must know that does not stop the run (``kind``: the run log's
    kind for it, ``warning`` unless it has its own, e.g. ``calibration_forced``)."""

    text: str
    kind: str = "warning"

    @property
    def message(self) -> str:
        return self.text


@dataclass(frozen=True, slots=True)
class Finished(Event):
    """The run ended; ``result`` is its :class:`bench.run.result.RunResult`."""

    result: Any


def log_kind(event: Event) -> str | None:
    """The run log's kind for an event that is a row of its events table, else None."""
    if isinstance(event, (Logged, Warning)):
        return event.kind
    return event.log_kind


class Display:
    """A subscriber that may drop updates but never blocks or stops the run."""

    def __init__(self) -> None:
        self.dropped = 0              # updates not shown
        self.lost: str | None = None  # why the display was detached (None: attached)

    def __call__(self, event: Event) -> None:  # pragma: no cover - the interface
        raise NotImplementedError


@dataclass
class EventBus:
    """Synchronous publication to the writers, then to the displays (in subscription order)."""

    writers: list[Callable[[Event], None]] = field(default_factory=list)
    displays: list[Callable[[Event], None]] = field(default_factory=list)
    lost: list[str] = field(default_factory=list)  # "<display>: <why>" of each detached display
    detached: list[Callable[[Event], None]] = field(default_factory=list)

    def publish(self, event: Event) -> None:
        for w in self.writers:
            w(event)
        if self.displays:
            self._show(event)

    def _show(self, event: Event) -> None:
        for d in list(self.displays):
            try:
                d(event)
            except Exception as exc:  # noqa: BLE001 - a display never ends a run
                self.displays.remove(d)
                self.detached.append(d)
                why = f"{type(exc).__name__}: {exc}"
                if isinstance(d, Display):
                    d.dropped += 1
                    d.lost = why
                else:
                    self.lost.append(f"{getattr(d, 'name', type(d).__name__)} lost ({why})")

    def dropped(self) -> int:
        """Updates the displays did not show (each display's own count)."""
        return sum(d.dropped for d in self.displays + self.detached if isinstance(d, Display))
