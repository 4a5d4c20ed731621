"""What a run produced (:class:`RunResult`) and where its time went (:class:`Timing`).

The engine returns a result; it does not choose an exit code. A result carries its final
state, the reason, the verdict and, for a run that did not end cleanly, its :class:`Cause`;
the command line maps those to exit codes (:mod:`bench.cli.exits`)."""
from __future__ import annotations

import enum
from dataclasses import dataclass, field

from bench.analysis.verdict import Verdict


class Cause(str, enum.Enum):
    """Why a run (or the work after it) did not end cleanly."""

    STOPPED = "stopped"            # an operator's stop: signal, STOP file, another door
    DEVICE = "device"              # a device fault
    LOST_STEPS = "lost_steps"      # encoders disagree with the commanded steps
    STORAGE = "storage"            # the run log cannot be written or read
    CLOSE_FAILED = "close_failed"  # closing the rig (stopping its motors) failed


@dataclass
class Timing:
    """Where the wall time went: inside driver calls, waiting on the clock, the rest is ours."""

    wall_s: float = 0.0
    device_s: float = 0.0
    wait_s: float = 0.0
    log_s: float = 0.0
    frames: int = 0
    cpu_s: float | None = None         # engine thread's CPU time (EngineOptions.cpu_timing)
    device_cpu_s: float | None = None  # ... of which inside driver calls
    device_calls: int = 0              # driver calls the engine made (each timed one)
    # requests sent on each link during the run (drivers.base.link_requests: a request and
    # its replies is one bus transaction, retries included); None for a link that keeps no count
    link_requests: dict[str, int | None] = field(default_factory=dict)
    # the bus work of the run on each link (drivers.link.bus_counts, the difference over the
    # run): {link: {transactions, bytes_sent, bytes_received, wire_s}}; logged (bench.store.bus)
    bus: dict[str, dict] = field(default_factory=dict)

    @property
    def bus_transactions(self) -> int | None:
        """Requests sent on all links (None when no link counts them)."""
        counted = [n for n in self.link_requests.values() if n is not None]
        return sum(counted) if counted else None

    @property
    def overhead_s(self) -> float:
        """Controller's own time: wall minus device calls minus clock waits (s)."""
        return self.wall_s - self.device_s - self.wait_s

    @property
    def overhead_cpu_s(self) -> float | None:
        """Engine thread CPU time outside driver calls (s): the overhead without the noise of
        other threads and processes sharing the CPUs; None unless measured."""
        if self.cpu_s is None or self.device_cpu_s is None:
            return None
        return self.cpu_s - self.device_cpu_s


@dataclass
class RunResult:
    """What a run produced: its id, final status, statistics, verdict and why it ended."""

    run_id: int
    status: str
    reason: str | None
    summary: dict
    verdict: Verdict
    cause: Cause | None
    log_path: str
    frames_logged: int
    frames_planned: int
    timing: Timing = field(default_factory=Timing)
    # what went wrong after the run ended (closing the rig, an event the log could not take)
    after: list[Cause] = field(default_factory=list)
    dropped_updates: int = 0  # updates the displays (progress, live view) did not show

    @property
    def passed(self) -> bool:
        """True when the run completed and met every criterion."""
        return self.verdict.passed

    def line(self) -> str:
        """One-line summary for the end of `bench scan`."""
        p = self.summary.get("pointing_urad") or {}
        fmt = lambda v: "n/a" if v is None else f"{v:.2f}"  # noqa: E731
        src = self.summary.get("source", "?")
        enc = self.summary.get("encoder_urad") or {}
        # beside the truth sensor's figure, what the encoders say (through the model)
        also = f" (encoders: rms {fmt(enc.get('rms'))})" if src == "truth" else ""
        sweep = ""
        if "cross_scan_urad" in self.summary:   # a continuous sweep: its window figures too
            mx = lambda k: fmt((self.summary.get(k) or {}).get("max"))  # noqa: E731
            sweep = (f"; sweep ({self.summary.get('sweep_source', src)}) max cross-scan "
                     f"{mx('cross_scan_urad')}, along-scan {mx('along_scan_urad')}, smear "
                     f"{mx('smear_urad')} µrad")
        return (f"run {self.run_id} {self.status}: {self.frames_logged}/{self.frames_planned} frames, "
                f"{src} pointing error max {fmt(p.get('max'))} "
                f"rms {fmt(p.get('rms'))} µrad{also}{sweep}; {self.verdict.line()}")
