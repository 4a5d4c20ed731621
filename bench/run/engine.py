"""The run engine: a plan, a rig and a run log in; moved axes, measured frames and a
verdict out.

Per frame: command both axes, wait (polling both statuses on the rig's clock) until both
stand at their targets, apply the scene's settle rule (a fixed dwell; or encoder-stable
within N counts, with a timeout that logs an event and flags the frame), read both
encoders and the truth sensor, compare, and commit the frame to the log. Frames the planner
marks ``settle=False`` (inside an E/W sweep row) are read as soon as the axes arrive: the
drivers give no position-triggered capture, so a sweep is stepped frame to frame without the
settle rule rather than cruised through. With a unidirectional approach (scene ``[scan]
approach``) an axis whose move would end against the approach direction (or whose arrival
side is unknown, after homing) goes to its overshoot point first, then both axes to the
target: the gear backlash is then always taken up on the same side. The frame's commanded
steps are the target's; the run summary counts the frames that needed the extra move.

Operator control (checked between frames, never inside one):
  * ``<out>/PAUSE`` present: the engine pauses after the frame in flight (axes standing),
    and carries on with the next frame when the file is removed (nothing re-read, nothing
    redone);
  * ``<out>/STOP`` present, Ctrl-C (SIGINT) or SIGTERM: the axes are stopped, the run is
    marked aborted with the reason, exit code 130.
A device error stops every axis (each in its own try), marks the run aborted with the
error text, exit code 3. A storage fault (the log cannot be written: disk full, I/O error,
read-only) stops every axis first, then, best effort, marks the run aborted with the fault
(folding the WAL back once if even that small write does not fit) and logs an ``abort``
event; when the log cannot take even that, the operator is told on stderr that it still says
``running`` and how to resume it; exit code 4, never a traceback. A storage fault while an
abort is recorded keeps that abort's exit code and adds itself to the reason.
``resume=RUN`` carries on run RUN, skipping the frames it logged.
"""
from __future__ import annotations

import contextlib
import dataclasses
import errno
import json
import math
import os
import signal
import sqlite3
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, TextIO

from bench.run import stop
from bench.analysis.compare import FrameColumns, compare_frame, summarize
from bench.errors import (EXIT_DEVICE, EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_STORAGE,
                          InputError, StorageFault)
from bench.scene.motion import approach_points, move_time, overshoot_steps
from bench.store.runlog import RunBusy, RunLog, RunLogError, content_hash, storage_fault
from bench.analysis.verdict import Verdict, judge, needed_statistics
from drivers.base import axis_statuses, drain_retries, link_requests, read_encoders
from drivers.clock import REAL_CLOCK
from drivers.errors import DeviceError, DeviceFault, DeviceTimeout
from bench.model.roles import AXIS_ROLES as ROLES

# Ctrl-C, kill, a dropped terminal or ssh session, Ctrl-\\: each stops the axes and marks the
# run aborted (exit 130); none may kill the process with the axes moving.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)


class StopRequested(Exception):
    """The operator asked to stop (signal or STOP file); carries the reason."""


class LostStepsAbort(Exception):
    """Encoders disagree with the commanded steps beyond the scene's threshold."""


@dataclass
class EngineOptions:
    """Engine tuning. Times in seconds of the rig clock unless said otherwise."""

    poll_s: float = 0.002            # status poll interval while axes move
    predict_moves: bool = True       # sleep through the predicted profile before polling
    predict_margin: float = 0.9      # ... for this fraction of its predicted duration
    move_timeout_s: float = 120.0    # a move (or a homing) longer than this is a device timeout
    arrive_timeout_s: float = 0.5    # standing off target this long (no fault) is a device fault
    sample_s: float = 0.002          # encoder sampling interval of the encoder settle rule
    stable_samples: int = 3          # consecutive samples within N counts = settled
    control_dir: Path | None = None  # where PAUSE / STOP files are looked for (None: no files)
    pause_poll_s: float = 0.2        # wall-clock poll while paused
    pause_clock: object = REAL_CLOCK  # what a pause waits on (the operator's time, not the rig's)
    progress: TextIO | None = None   # progress bar stream (stderr in the CLI); None: silent
    progress_every: int = 0          # non-TTY: one line per N frames (0: about 10 lines per run)
    handle_signals: bool = True      # trap SIGINT/SIGTERM (main thread only)
    home_at_start: bool = True       # home axes that are not homed (always on resume)
    announce: Callable[[str], None] | None = None  # called with "run N ..." at start
    cpu_timing: bool = False         # also account thread CPU time (benchmarks)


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
        if self.cpu_s is None:
            return None
        return self.cpu_s - self.device_cpu_s


@dataclass
class RunResult:
    """What a run produced: its id, final status, statistics, verdict and exit code."""

    run_id: int
    status: str
    reason: str | None
    summary: dict
    verdict: Verdict
    exit_code: int
    log_path: str
    frames_logged: int
    frames_planned: int
    timing: Timing = field(default_factory=Timing)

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
        return (f"run {self.run_id} {self.status}: {self.frames_logged}/{self.frames_planned} frames, "
                f"{src} pointing error max {fmt(p.get('max'))} "
                f"rms {fmt(p.get('rms'))} µrad{also}; {self.verdict.line()}")


class Progress:
    """Plain-text progress on a stream: ``\\r`` updates on a TTY, a line per N frames otherwise."""

    def __init__(self, stream: TextIO | None, total: int, done: int, every: int = 0):
        self.stream, self.total, self.start_done = stream, total, done
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self.every = every or max(1, total // 10)
        self.t0 = time.monotonic()
        self._last = 0.0
        self.lost: str | None = None  # why the stream was dropped (closed, full, ...)

    def _write(self, text: str) -> None:
        """Write and flush; a stream that cannot take it (closed, /dev/full, a vanished
        terminal) is dropped, with the reason kept in ``lost``: a display never ends a run."""
        if self.stream is None:
            return
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError) as exc:
            self.stream, self.lost = None, f"{type(exc).__name__}: {exc}"

    def update(self, done: int, err: float | None, worst: float) -> None:
        """Show ``done`` of the frames, the last frame's error and the worst so far (µrad)."""
        if self.stream is None:
            return
        now = time.monotonic()
        new = done - self.start_done
        left = (self.total - done) * (now - self.t0) / new if new > 0 else float("nan")
        e = "n/a" if err is None or not math.isfinite(err) else f"{err:.1f}"
        text = (f"{done}/{self.total} frames, {_hms(left)} left, "
                f"error {e} µrad (max {worst:.1f})")
        if self.tty:
            if now - self._last < 0.1 and done < self.total:
                return  # repaint at most 10 times a second
            self._last = now
            width = 24
            fill = int(width * done / self.total) if self.total else width
            self._write(f"\r[{'#' * fill}{'.' * (width - fill)}] {text}\x1b[K"
                        + ("\n" if done >= self.total else ""))
        elif done % self.every == 0 or done >= self.total:
            self._write(text + "\n")

    def note(self, text: str) -> None:
        """One line of text (pause, resume, abort) on its own line, off the progress bar."""
        self._write(("\n" if self.tty else "") + text + "\n")


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "--:--:--"
    s = int(round(s))
    return f"{s // 3600:02d}:{s // 60 % 60:02d}:{s % 60:02d}"


class Engine:
    """Runs one plan on one open rig, logging to one run log."""

    def __init__(self, scene, plan, rig, log: RunLog, *, scene_text: str, rig_text: str,
                 options: EngineOptions | None = None, label: str | None = None,
                 start_events=()):
        self.scene, self.plan, self.rig, self.log = scene, plan, rig, log
        # (kind, message) events logged as the run starts or resumes (a forced calibration)
        self.start_events = list(start_events)
        # encoder angles go through the gimbal in their own frame (bench.analysis.compare): a
        # calibration's frames differ by its encoder-minus-commanded angle; uncalibrated, 0
        cal = getattr(scene, "calibration", None)
        self._enc_minus_cmd = getattr(cal, "encoder_minus_commanded", None) or (0.0, 0.0)
        self.scene_text, self.rig_text, self.label = scene_text, rig_text, label
        self.opt = options or EngineOptions()
        self.cfg = rig.config
        self.clock = rig.clock
        self.axes = [rig.axes[r] for r in ROLES]
        self.encoders = [rig.encoders[r] for r in ROLES]
        self.truth = getattr(rig, "truth", None)
        self._devices = self.axes + self.encoders + ([self.truth] if self.truth is not None else [])
        self.timing = Timing()
        self._cpu = bool(self.opt.cpu_timing)
        if self._cpu:
            self.timing.cpu_s = self.timing.device_cpu_s = 0.0
        self._worst = 0.0  # largest judged error so far (µrad), for the progress line
        self._stop_reason: str | None = None
        self._display_lost: str | None = None  # why the announce stream was dropped
        self._baseline = (0.0, 0.0)  # encoder minus commanded after homing, counts
        self._pos: tuple[int, int] | None = None  # where the axes stand (steps), when known
        # unidirectional approach: +1 / -1 (0: direct), overshoot steps per axis, and the
        # side each axis last arrived from (0: unknown, as after homing)
        self._sign = {"positive": 1, "negative": -1}.get(getattr(scene, "approach", "direct"), 0)
        self._arrived = (0, 0)
        self.approach_moves = 0
        if self._sign:
            self._overshoot = overshoot_steps(scene, self.cfg)
        d = self.opt.control_dir
        self._stop_file = None if d is None else str(Path(d) / "STOP")
        self._pause_file = None if d is None else str(Path(d) / "PAUSE")
        self.run_id: int | None = None
        self._resumed_note: str | None = None  # the "resumed" event's text, on a resume
        self._frames_before = 0                # frames the run had logged before this process

    # -- instrumentation: every device call and clock wait is timed --------------------------
    def _dev(self, fn, *args):
        self.timing.device_calls += 1
        t = time.perf_counter()
        if self._cpu:
            c = time.thread_time()
        try:
            return fn(*args)
        finally:
            self.timing.device_s += time.perf_counter() - t
            if self._cpu:
                self.timing.device_cpu_s += time.thread_time() - c

    def _sleep(self, dt: float) -> None:
        t = time.perf_counter()
        try:
            self.clock.sleep(dt)
        finally:
            self.timing.wait_s += time.perf_counter() - t

    def _now(self) -> float:
        return self.clock.now()

    # -- the run -------------------------------------------------------------------------------
    def run(self, resume: int | None = None) -> RunResult:
        """Run (or resume) the plan; returns the result. Raises InputError before any motion.

        The stop signals are trapped from before the run is created in the log until after it
        is marked finished: a signal at any moment between gives a finished (aborted) run,
        never one left ``running``."""
        restore = self._trap_signals()
        try:
            return self._run(resume)
        finally:
            restore()

    def _announce(self, text: str) -> None:
        """The operator's "run N ..." line; a display that cannot take it never ends a run."""
        if self.opt.announce is None:
            return
        try:
            self.opt.announce(text)
        except (OSError, ValueError) as exc:
            self.opt.announce = None
            self._display_lost = f"{type(exc).__name__}: {exc}"

    def _run(self, resume: int | None) -> RunResult:
        self.plan.check_limits(self.cfg)  # whole plan, before the first move
        frames = list(self.plan.frames)
        if resume is not None:
            done = self._open_resumed(resume, len(frames))
        else:
            try:  # created and claimed in one transaction: one live run per folder
                self.run_id = self.log.start_run(
                    scene_path=str(self.scene.path), scene_text=self.scene_text,
                    rig_text=self.rig_text, rig_path=str(self.cfg.path),
                    planned_frames=len(frames), label=self.label, claim=True)
            except RunBusy as exc:
                raise busy_folder(exc, Path(self.log.path).parent) from None
            done = set()
            self._announce(f"run {self.run_id}: {self.scene.name}, {len(frames)} frames, "
                           f"log {self.log.path}")
        rid = self.run_id
        todo = [f for f in frames if (f.repeat, f.index) not in done]
        self._frames_before = len(frames) - len(todo)
        progress = Progress(self.opt.progress, len(frames), len(frames) - len(todo),
                            self.opt.progress_every)
        status, reason, code = "completed", None, EXIT_OK
        fault = None          # a StorageFault: the log could not be written (or read)
        fault_event = None    # a device fault's text, for its "fault" event
        requests0 = link_requests(self._devices)
        wall0 = time.perf_counter()
        cpu0 = time.thread_time()
        try:
            if self._resumed_note is not None:
                self._event("resumed", self._resumed_note)
            for kind, message in self.start_events:
                self._event(kind, message)
            self._check_stop()  # a stop recorded during start-up: before homing moves anything
            self._prepare(homing=resume is not None)
            n_done = len(frames) - len(todo)
            for fr in todo:
                self._between_frames(progress)
                rec, samples = self._measure(fr)
                t = time.perf_counter()
                self._log_frame(rid, rec, samples)
                self._log_retries()
                self.timing.log_s += time.perf_counter() - t
                self.timing.frames += 1
                n_done += 1
                err = rec.get("truth_err_urad", rec.get("enc_err_urad"))
                if err is not None and math.isfinite(err):
                    self._worst = max(self._worst, abs(err))
                progress.update(n_done, err, self._worst)
        except StopRequested as exc:
            status, reason, code = "aborted", str(exc), EXIT_INTERRUPTED
            self._stop_all()
        except KeyboardInterrupt:  # signals not trapped (not the main thread, or turned off)
            status, reason, code = "aborted", "stopped by SIGINT", EXIT_INTERRUPTED
            self._stop_all()
        except DeviceError as exc:
            status, reason, code = "aborted", f"device fault: {exc}", EXIT_DEVICE
            self._stop_all()  # first: the motors must not wait for the log
            fault_event = str(exc)
        except LostStepsAbort as exc:
            status, reason, code = "aborted", f"lost steps: {exc}", EXIT_DEVICE
            self._stop_all()
        except BaseException as exc:
            self._stop_all()  # first, whatever it is: the motors must not wait for the log
            fault = self._storage_fault(exc)
            if fault is None:  # a bug: recorded where the log can take it, then raised
                try:
                    self.log.event(rid, "error", f"{type(exc).__name__}: {exc}", t=self._safe_now())
                    self.log.finish(rid, "failed", f"{type(exc).__name__}: {exc}")
                except Exception as log_exc:  # noqa: BLE001 - the error itself is what to see
                    self._say(f"run {rid} failed ({type(exc).__name__}: {exc}); the log could "
                              f"not record it: {log_exc}")
                raise
            status, reason, code = "aborted", str(fault), EXIT_STORAGE
        finally:
            self.timing.wall_s += time.perf_counter() - wall0
            if self._cpu:
                self.timing.cpu_s += time.thread_time() - cpu0
            for name, n in link_requests(self._devices).items():
                n0 = requests0.get(name)
                self.timing.link_requests[name] = None if n is None or n0 is None else n - n0
        if fault is None:
            try:
                self._log_retries()
                if fault_event is not None:
                    self._event("fault", fault_event)
                lost = progress.lost or self._display_lost
                if lost is not None:  # the log keeps what the operator's screen could not
                    self._event("warning", f"progress display lost ({lost}); the run went on")
                if status != "completed":
                    self.log.event(rid, "abort", reason, t=self._safe_now())
                self.log.finish(rid, status, reason)
            except Exception as exc:  # noqa: BLE001 - only a storage fault is handled here
                fault = self._storage_fault(exc)
                if fault is None:
                    raise
                if status == "completed":  # every frame is logged, but the run is not closed
                    status, reason, code = "aborted", str(fault), EXIT_STORAGE
                    self._stop_all()  # standing already; a stop costs nothing
                else:  # the first cause keeps its exit code; the reason tells both
                    reason = f"{reason}; then {fault}"
        note = self._mark_aborted(reason) if fault is not None else None
        if note is not None:
            reason = f"{reason}; {note}"
        if status != "completed":
            progress.note(f"run {rid} aborted: {reason}")
            if note is not None and progress.stream is None:  # the operator must still know
                self._say(f"run {rid} aborted: {reason}")
        return self.result(status, reason, code)

    def _storage_fault(self, exc: BaseException):
        """``exc`` as a :class:`StorageFault` when it is one: the log's own (RunLog turns its
        storage errors into them), or an SQLite error saying full / I/O error / read-only /
        cannot open (only the log speaks SQLite). None for anything else (an ``OSError`` from a
        driver is not the log's)."""
        if isinstance(exc, StorageFault):
            return exc
        if isinstance(exc, sqlite3.OperationalError):
            return storage_fault(self.log.path, exc)
        return None

    def _log_frame(self, rid: int, rec: dict, samples) -> None:
        """Commit one frame; the log's storage failing (or an SQLite error that says so from a
        log that does not translate it) is a :class:`StorageFault`."""
        try:
            self.log.log_frame(rid, rec, samples)
        except sqlite3.OperationalError as exc:
            fault = storage_fault(self.log.path, exc, f"logging frame {rec.get('idx')} repeat "
                                                      f"{rec.get('repeat')} of run {rid}")
            if fault is None:
                raise
            raise fault from exc

    def _mark_aborted(self, reason: str) -> str | None:
        """After a storage fault: mark the run aborted with the reason, then log its "abort"
        event, each best effort (the log may take a small write after refusing a frame).
        Returns None when the run is marked, else what the operator must know and do."""
        try:
            try:
                self.log.finish(self.run_id, "aborted", reason)
            except StorageFault:  # the WAL may be what is full: fold it back, then once more
                self.log.checkpoint()
                self.log.finish(self.run_id, "aborted", reason)
        except Exception as exc:  # noqa: BLE001 - already failing; say so, never a traceback
            return (f"the log could not be marked aborted either ({exc}); it still says "
                    f"running: once the log can be written, `bench scan {self.scene.path} --out "
                    f"{Path(self.log.path).parent} --resume {self.run_id}` finishes the run")
        try:
            self.log.event(self.run_id, "abort", reason, t=self._safe_now())
        except Exception:  # noqa: BLE001 - the status holds the reason; the event is extra
            pass
        return None

    def _say(self, text: str) -> None:
        """A line for the operator on stderr (when the engine has no display to put it on)."""
        try:
            sys.stderr.write(text + "\n")
            sys.stderr.flush()
        except (OSError, ValueError, AttributeError):
            pass

    def result(self, status: str, reason: str | None, code: int | None = None) -> RunResult:
        """Summarise the run's logged frames (all of them, across resumes) and judge them.

        A log that cannot be read back (a storage fault) gives no summary: the run fails with
        exit code 4 (or the code of the abort it is part of), counting the frames this engine
        knows were committed."""
        crit = self.scene.criteria
        try:
            # the columns the summary reads, one at a time: not every frame row at once
            frames = FrameColumns.from_log(self.log, self.run_id)
            resumed = [e["wall_time"] for e in self.log.events(self.run_id, "resumed")]
        except Exception as exc:  # noqa: BLE001 - only a storage fault is handled here
            fault = self._storage_fault(exc)
            if fault is None:
                raise
            why = f"run {status}" + (f": {reason}" if reason else "")
            verdict = Verdict(False, (), (why, f"no summary: the log cannot be read back ({fault})")
                              if status != "completed" or reason else
                              (f"no summary: the log cannot be read back ({fault})",))
            if code is None or code in (EXIT_OK, EXIT_FAILED):
                code = EXIT_STORAGE
            return RunResult(self.run_id, status, reason, {}, verdict, code, str(self.log.path),
                             self._frames_before + self.timing.frames, len(self.plan.frames),
                             self.timing)
        summary = summarize(frames, ground=self.scene.sub_lon is not None, resumed=resumed,
                            want=sorted(needed_statistics(crit)))
        if self._sign:  # frames that needed an overshoot leg (this process's share of the run)
            summary["approach_moves"] = self.approach_moves
        verdict = judge(summary, crit, status=status, reason=reason)
        if code is None or code == EXIT_OK:
            code = EXIT_OK if verdict.passed else EXIT_FAILED
        return RunResult(self.run_id, status, reason, summary, verdict, code, str(self.log.path),
                         len(frames), len(self.plan.frames), self.timing)

    def _refuse_another_rig(self, run_id: int, row: dict) -> None:
        """A run's frames are judged together: they must all come from one rig. "Another
        rig" is another parsed rig (:func:`bench.scene.config.rig_hash`): comments, layout and the
        file's path do not count; a rig text that cannot be parsed back is compared as text."""
        from bench.scene.config import logged_rig, rig_hash

        try:
            same = rig_hash(logged_rig(row["rig_text"], f"run {run_id}")) == rig_hash(self.cfg)
        except InputError:
            same = row["rig_text"] == self.rig_text
        if not same:
            raise InputError(f"run {run_id} ran on another rig ({row['rig_path']}) than this "
                             f"one ({self.cfg.path}): its frames and these would be judged "
                             f"together; resume it with the rig it started on", "--resume")

    def _open_resumed(self, run_id: int, planned: int) -> set:
        try:
            row = self.log.run(run_id)
        except RunLogError:
            raise InputError(f"no run {run_id} in {self.log.path}", "--resume") from None
        if row["scene_hash"] != content_hash(self.scene_text):
            raise InputError(f"run {run_id} was made with a different scene "
                             f"({row['scene_path']}, content changed); cannot resume it", "--resume")
        if row["status"] == "completed":
            raise InputError(f"run {run_id} is already completed; nothing to resume", "--resume")
        self._refuse_another_rig(run_id, row)
        owner = self.log.live_owner(run_id) if row["status"] == "running" else None
        if owner is not None:  # two processes must never drive one bench through one run
            raise InputError(f"run {run_id} is still running in process {owner} on this machine; "
                             f"stop it first (touch {Path(self.log.path).parent / 'STOP'}) or let it end",
                             "--resume")
        done = self.log.done_keys(run_id)
        # the same scene text must still plan the same frames (a changed planner or rig
        # would make "skip the logged frames" skip the wrong ones)
        planned_at = {(f.repeat, f.index): (f.ew, f.ns) for f in self.plan.frames}
        for f in self.log.frames(run_id, ["repeat", "idx", "target_ew", "target_ns"]):
            want = planned_at.get((f["repeat"], f["idx"]))
            if want is None or abs(want[0] - f["target_ew"]) > 1e-12 or abs(want[1] - f["target_ns"]) > 1e-12:
                raise InputError(f"run {run_id} logged frame {f['idx']} (repeat {f['repeat']}) at a target "
                                 f"today's plan does not have; the plan changed, cannot resume", "--resume")
        self.run_id = run_id
        try:  # the liveness check and the claim in one transaction (two resumes at once)
            self.log.claim(run_id, status="running")
        except RunBusy as exc:
            raise (InputError(str(exc), "--resume") if exc.run_id == run_id
                   else busy_folder(exc, Path(self.log.path).parent)) from None
        # logged by _run, where a log that cannot take it aborts the claimed run with the reason
        self._resumed_note = (f"{len(done)} of {planned} frames already logged; previous status "
                              f"{row['status']}" + (f" ({row['reason']})" if row["reason"] else ""))
        self._announce(f"run {run_id}: resumed, {len(done)}/{planned} frames already logged, "
                       f"log {self.log.path}")
        return done

    def _safe_now(self) -> float | None:
        try:
            return self._now()
        except Exception:
            return None

    def _event(self, kind: str, message: str) -> None:
        self.log.event(self.run_id, kind, message, t=self._safe_now())

    def _log_retries(self) -> None:
        """One "retry" event per request a driver re-sent since the last call: the faults the
        drivers absorbed do not stop the run, but the log shows every one."""
        for note in drain_retries(self._devices):
            self._event("retry", note)

    # -- control -------------------------------------------------------------------------------
    def _trap_signals(self):
        if not self.opt.handle_signals or threading.current_thread() is not threading.main_thread():
            return lambda: None
        old = {}

        def handler(signum, _frame):
            self._stop_reason = signal.Signals(signum).name

        for s in STOP_SIGNALS:
            old[s] = signal.signal(s, handler)
        if stop.requested is not None:  # recorded before this trap (start-up): taken over
            self._stop_reason = stop.requested

        def restore():
            for s, h in old.items():
                signal.signal(s, h)
        return restore

    def _check_stop(self) -> None:
        if self._stop_reason is not None:
            raise StopRequested(f"stopped by {self._stop_reason}")
        if self._stop_file is not None and os.path.exists(self._stop_file):
            raise StopRequested(f"stopped by STOP file {self._stop_file}")

    def _between_frames(self, progress: Progress) -> None:
        self._check_stop()
        if self._pause_file is None or not os.path.exists(self._pause_file):
            return
        pause = Path(self._pause_file)
        self._event("pause", f"{pause} present; axes standing")
        progress.note(f"paused: remove {pause} to resume, create {self._stop_file} to stop")
        while pause.exists():
            self._check_stop()
            self.opt.pause_clock.sleep(self.opt.pause_poll_s)
        self._check_stop()
        self._event("resume", f"{pause} removed")
        progress.note("resumed")

    def _stop_all(self) -> None:
        """Stop every axis, best effort: each in its own try, so one dead link stops no other;
        then log a ``stop_failed`` event for each that could not be told (after every stop
        was sent: no axis waits for the log)."""
        failed = []
        for role, ax in zip(ROLES, self.axes):
            try:
                ax.stop()
            except Exception as exc:  # noqa: BLE001 - we are already failing; record and go on
                failed.append(f"{role}: {exc}")
        for text in failed:
            try:
                self._event("stop_failed", text)
            except Exception:  # noqa: BLE001 - the log itself failing must not hide the abort
                pass

    # -- motion --------------------------------------------------------------------------------
    def _prepare(self, homing: bool) -> None:
        for ax in self.axes:
            self._dev(ax.enable)
        sts = self._dev(axis_statuses, self.axes)
        need = [ax for ax, st in zip(self.axes, sts) if homing or not st.homed]
        if need and (self.opt.home_at_start or homing):
            self._home(need)
        else:
            self._take_baseline()

    def _take_baseline(self) -> None:
        """Encoder-minus-commanded angle (counts) of both axes standing after homing: the
        constant zero offsets, which lost-step detection must not mistake for lost steps."""
        sts = self._dev(axis_statuses, self.axes)
        rd = self._dev(read_encoders, self.encoders)
        self._baseline = (0.0, 0.0)
        self._pos = tuple(s.position for s in sts)
        self._arrived = (0, 0)  # homed: which side the gears rest on is not ours to know
        self._baseline = self._lost_steps(self._pos, rd)
        self._event("baseline", "encoder minus commanded at %s: %.0f (ns) / %.0f (ew) counts"
                    % (tuple(s.position for s in sts), *self._baseline))

    def _home(self, axes) -> None:
        for ax in axes:
            self._dev(ax.home)
        t0 = self._now()
        still_since = None
        while True:
            sts = self._dev(axis_statuses, axes)
            self._raise_faults(axes, sts)
            if all(not s.moving and s.homed for s in sts):
                self._take_baseline()
                return
            now = self._now()
            if any(s.moving for s in sts):
                still_since = None
            elif still_since is None:
                still_since = now
            elif now - still_since > 4 * self.opt.arrive_timeout_s:
                ax = next(a for a, s in zip(axes, sts) if not s.homed)
                raise DeviceFault(_name(ax), "standing but not homed, with no fault reported", "home")
            if now - t0 > self.opt.move_timeout_s:
                raise DeviceTimeout(_name(axes[0]), f"homing not done after {self.opt.move_timeout_s:g} s",
                                    "home")
            self._check_stop()
            self._sleep(self.opt.poll_s)

    def _raise_faults(self, axes, sts) -> None:
        for ax, st in zip(axes, sts):
            if st.fault:
                raise DeviceFault(_name(ax), f"axis reports fault {st.fault!r}", "status")

    def _predicted_move_s(self, targets) -> float:
        """Duration (s) of the slower axis's trapezoidal profile from where the axes stand."""
        if self._pos is None:
            return 0.0
        return max(float(move_time(x1 - x0, self.cfg.axes[role].max_speed, self.cfg.axes[role].accel))
                   for role, x0, x1 in zip(ROLES, self._pos, targets))

    def _move(self, targets: tuple[int, int]) -> float:
        """Command both axes, then wait until both stand at their targets; returns the time."""
        for ax, tgt in zip(self.axes, targets):
            self._dev(ax.move_to, int(tgt))
        t0 = self._now()
        if self.opt.predict_moves:
            # Sleep through most of the predicted profile (in slices, so Ctrl-C is prompt):
            # status polls are bus transactions, and polling a move we know is running only
            # loads the bus. Completion is still decided by the polled status.
            left = self.opt.predict_margin * self._predicted_move_s(targets)
            while left > 0 and self._stop_reason is None:
                dt = min(left, 0.05)
                self._sleep(dt)
                left -= dt
        still_since = None
        while True:
            sts = self._dev(axis_statuses, self.axes)
            self._raise_faults(self.axes, sts)
            if all(not s.moving and s.position == t for s, t in zip(sts, targets)):
                self._pos = targets
                return self._now()
            now = self._now()
            if any(s.moving for s in sts):
                still_since = None
            elif still_since is None:
                still_since = now
            elif now - still_since > self.opt.arrive_timeout_s:
                # standing, no fault, not at the target: the drive refused or cut the move
                ax, st, tgt = next((a, s, t) for a, s, t in zip(self.axes, sts, targets)
                                   if s.position != t)
                raise DeviceFault(_name(ax), f"stopped at {st.position} steps, not at the "
                                  f"commanded {tgt}, with no fault reported", "move_to")
            if now - t0 > self.opt.move_timeout_s:
                raise DeviceTimeout(_name(self.axes[0]), f"move to {targets} not done after "
                                    f"{self.opt.move_timeout_s:g} s", "move_to")
            if self._stop_reason is not None:
                self._check_stop()  # Ctrl-C mid-move: stop now, not after the frame
            self._sleep(self.opt.poll_s)

    def _approach(self, targets: tuple[int, int]) -> float:
        """Move to the targets; with a unidirectional approach, first to the overshoot point
        of each axis that would arrive from the wrong side. Returns the time of arrival."""
        if self._sign:
            known = self._pos is not None
            via, need = approach_points(
                self._pos if known else targets, targets, self._sign, self._overshoot,
                [not known or a != self._sign for a in self._arrived])
            if need.any():
                self.approach_moves += 1
                self._move(tuple(int(v) for v in via))
        t = self._move(targets)
        if self._sign:
            self._arrived = (self._sign, self._sign)  # every axis's last move ran that way
        return t

    def _settle(self, fr, t_moved: float):
        """Apply the settle rule; returns (readings, samples, ok)."""
        st = self.scene.settle
        if not getattr(fr, "settle", True):
            # inside an E/W sweep row the planner asks for no settle: read on arrival
            return self._dev(read_encoders, self.encoders), [], True
        if st.kind == "dwell":
            if st.dwell_s > 0:
                self._sleep(st.dwell_s)
            return self._dev(read_encoders, self.encoders), [], True
        if st.dwell_s > 0:
            self._sleep(st.dwell_s)
        samples = []
        k = max(2, self.opt.stable_samples)
        while True:
            rd = self._dev(read_encoders, self.encoders)
            samples.append((rd[0].t, rd[0].counts, rd[1].counts))
            if len(samples) >= k:
                last = samples[-k:]
                if all(max(s[i] for s in last) - min(s[i] for s in last) <= st.counts for i in (1, 2)):
                    return rd, samples, True
            if self._now() - t_moved >= st.timeout_s:
                self._event("settle_timeout", f"frame {fr.index} repeat {fr.repeat}: encoders not "
                            f"stable within {st.counts} counts after {st.timeout_s:g} s; frame flagged")
                return rd, samples, False
            self._sleep(self.opt.sample_s)

    def _measure(self, fr):
        """Move to one frame, settle, read, compare: returns (frame record, settle samples)."""
        targets = (int(fr.steps_ns), int(fr.steps_ew))
        for attempt in (1, 2):
            t_start = self._now()
            t_moved = self._approach(targets)
            readings, samples, ok = self._settle(fr, t_moved)
            truth = self._dev(self.truth.read) if self.truth is not None else None
            t_read = self._now()
            lost = self._lost_steps(targets, readings)
            worst = max(abs(x) for x in lost)
            thr = self.scene.lost_steps.threshold_counts
            if worst <= thr:
                break
            off = " and ".join(r for r, x in zip(ROLES, lost) if abs(x) > thr)
            msg = (f"frame {fr.index} repeat {fr.repeat}: axis {off} off: encoders differ from "
                   f"commanded steps by {lost[0]:.0f} (ns) / {lost[1]:.0f} (ew) counts, threshold {thr}")
            self._event("lost_steps", msg)
            if self.scene.lost_steps.action == "abort" or attempt == 2:
                raise LostStepsAbort(msg + ("" if attempt == 1 else " (again after re-homing)"))
            self._event("rehome", f"re-homing both axes after lost steps at frame {fr.index}")
            self._home(self.axes)
        a_ns, a_ew = self.cfg.axes["ns"], self.cfg.axes["ew"]
        e_ns, e_ew = self.cfg.encoders["ns"], self.cfg.encoders["ew"]
        cmd_beta = float(a_ns.to_angle(targets[0]))
        cmd_alpha = float(a_ew.to_angle(targets[1]))
        enc_beta = float(e_ns.to_angle(readings[0].counts))
        enc_alpha = float(e_ew.to_angle(readings[1].counts))
        rec = {
            "repeat": int(fr.repeat), "idx": int(fr.index), "kind": getattr(fr, "kind", "image"),
            "target_ew": float(fr.ew), "target_ns": float(fr.ns),
            "cmd_beta": cmd_beta, "cmd_alpha": cmd_alpha,
            "cmd_steps_ns": targets[0], "cmd_steps_ew": targets[1],
            "enc_counts_ns": int(readings[0].counts), "enc_counts_ew": int(readings[1].counts),
            "enc_beta": enc_beta, "enc_alpha": enc_alpha,
            "lost_steps_ns": float(lost[0]), "lost_steps_ew": float(lost[1]),
            "settle_s": float(t_read - t_moved), "settle_ok": int(ok),
            "t_start": float(t_start), "t_moved": float(t_moved), "t_read": float(t_read),
            "wall_time": time.time(),
        }
        rec.update(compare_frame(
            self.scene.mirror, target_ew=fr.ew, target_ns=fr.ns, cmd_beta=cmd_beta,
            cmd_alpha=cmd_alpha, enc_beta=enc_beta, enc_alpha=enc_alpha,
            truth=(truth.x, truth.y) if truth is not None else None, sub_lon=self.scene.sub_lon,
            mounting=getattr(self.cfg, "mounting", None), encoder_minus_commanded=self._enc_minus_cmd))
        return rec, samples

    def _lost_steps(self, targets, readings) -> tuple[float, float]:
        """Encoder angle minus commanded angle, in encoder counts, per axis (ns, ew), less the
        baseline taken after homing."""
        out = []
        for role, tgt, rd, b in zip(ROLES, targets, readings, self._baseline):
            a, e = self.cfg.axes[role], self.cfg.encoders[role]
            out.append((float(e.to_angle(rd.counts)) - float(a.to_angle(tgt))) * e.counts_per_rad - b)
        return tuple(out)


def _name(dev) -> str:
    return str(getattr(dev, "name", type(dev).__name__))


# -- the whole thing, from file names ------------------------------------------------------------

def rig_text_of(rig_cfg) -> str:
    """The rig's full text for the log: the built-in default as JSON, the file's text, or
    (a rig built from a dict, with no file behind it) the validated configuration as JSON."""
    from bench.scene.config import DEFAULT_RIG, DEFAULT_RIG_NAME, input_text

    if rig_cfg.path == DEFAULT_RIG_NAME:
        return json.dumps(DEFAULT_RIG, sort_keys=True)
    p = Path(str(rig_cfg.path))
    if p.is_file():
        return input_text(p)
    return json.dumps(dataclasses.asdict(rig_cfg), sort_keys=True, default=str)


CONTROL_FILES = ("STOP", "PAUSE")
# errors of the file system itself (read-only, full, over quota or the file size limit, I/O)
_STORAGE_ERRNOS = frozenset({errno.EROFS, errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO})


def busy_folder(exc: RunBusy, folder: Path) -> InputError:
    """A scan into a folder where another live process runs a run: refused, naming both."""
    return InputError(f"run {exc.run_id} is running in process {exc.pid} on this machine, and "
                      f"this folder's STOP, PAUSE and 'last' are that run's: give this scan "
                      f"another --out, or stop that run first (touch {folder / 'STOP'})",
                      str(folder))


def _refuse_busy_folder(out: Path, resume: int | None) -> None:
    """Before anything is opened: a live run in ``out``'s log refuses this scan (the atomic
    claim in the run log catches two scans started at the same moment)."""
    db = out / "runlog.sqlite"
    if not db.is_file():
        return
    with RunLog(db) as log:
        live = log.live_runs()
    for rid, pid in live:
        exc = RunBusy(rid, pid, db)
        raise InputError(str(exc), "--resume") if rid == resume else busy_folder(exc, out)


def _refuse_leftover_control_files(out: Path) -> None:
    """A STOP or PAUSE file already in the output folder before the run starts (left from an
    earlier run, or put there by hand) would stop or hold the new run at once: refuse to
    start, naming the file and how to clear it (exit 2, nothing opened, no run logged)."""
    for name in CONTROL_FILES:
        p = out / name
        if p.exists() or p.is_symlink():
            when = ""
            with contextlib.suppress(OSError):
                when = time.strftime(" (created %Y-%m-%d %H:%M:%S UTC)", time.gmtime(p.lstat().st_mtime))
            raise InputError(f"a {name} file is already there{when}, before this run started: "
                             f"it would {'stop' if name == 'STOP' else 'pause'} the run at once; "
                             f"remove it to start (rm {p})", str(p))


def run_scene(scene_path, *, rig_path=None, out_dir="runs", resume: int | None = None,
              scene=None, rig_cfg=None, progress: TextIO | None = None,
              announce: Callable[[str], None] | None = None, label: str | None = None,
              options: EngineOptions | None = None, calibration=None,
              force_calibration: bool = False, start_paused: bool = False) -> RunResult:
    """Load a scene and rig, plan, open the rig and the log ``<out_dir>/runlog.sqlite``, run.

    ``scene`` / ``rig_cfg`` override what is loaded from the files (the sweep varies the
    settle rule this way); the log still records the scene file's text. ``calibration`` (a
    `bench calibrate` file) replaces the scene's mirror. A calibration (flag or scene key)
    fitted on another rig, or recording none, is refused (InputError, before any motion)
    unless ``force_calibration``; then the run logs a ``calibration_forced`` event.
    A STOP or PAUSE file already in ``out_dir`` is refused (InputError): it is not this run's.
    ``start_paused`` creates ``<out_dir>/PAUSE`` once the rig is open: the run homes, then
    waits before its first frame until the file is removed.
    """
    from bench.scene.config import input_text, load_rig, load_scene
    from bench.scene.planner import make_plan
    from bench.run.rig import open_rig

    path = Path(scene_path)
    scene = scene if scene is not None else load_scene(path)
    scene_text = input_text(path)
    if label is not None:  # a varied scene is another scene: make its hash say so
        scene_text += f"\n# varied by the bench: {label}\n"
    if calibration is not None:
        from bench.analysis.calibration_file import apply_calibration

        scene = apply_calibration(scene, calibration)
    cal = getattr(scene, "calibration", None)
    if cal is not None:  # the gimbal is the file's content: the hash must say so
        scene_text += f"\n# mirror: calibration {cal.path} (sha256 {cal.sha256})\n"
    rig_cfg = rig_cfg if rig_cfg is not None else load_rig(rig_path)
    plan = make_plan(scene, rig_cfg)
    plan.check_limits(rig_cfg)
    mismatch = forced = None
    if cal is not None:
        from bench.analysis.calibration_file import approach_mismatch, check_calibration_rig

        forced = check_calibration_rig(scene, rig_cfg, force=force_calibration)
        if forced is not None:
            forced = f"--force-calibration: scanning with calibration {cal.path}, which {forced}"
        mismatch = approach_mismatch(scene)
    out = Path(out_dir)
    _refuse_busy_folder(out, resume)
    _refuse_leftover_control_files(out)
    if resume is not None and not (out / "runlog.sqlite").is_file():
        raise InputError(f"no run log {out / 'runlog.sqlite'} to resume run {resume} from", "--resume")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # before any motion
        if exc.errno in _STORAGE_ERRNOS:  # the storage's fault, not the command's
            raise StorageFault(out, exc.strerror, "creating the output folder") from None
        # a file in the way, no permission: bad input
        raise InputError(f"cannot create the output folder: {exc.strerror}", str(out)) from None
    # a copy: the caller's options may serve other runs (another out folder, no progress)
    opt = dataclasses.replace(options) if options is not None else EngineOptions()
    if opt.control_dir is None:
        opt.control_dir = out
    if progress is not None:
        opt.progress = progress
    if announce is not None:
        opt.announce = announce
    if mismatch is not None and opt.progress is not None:
        opt.progress.write(f"warning: {mismatch}\n")
    if forced is not None and opt.progress is not None:
        opt.progress.write(f"warning: {forced}\n")
    with RunLog(out / "runlog.sqlite") as log:
        # a simulated plant has the scene's mirror (a calibrated one: the mode it was fitted on)
        stop.check()  # a stop signal during start-up: before the rig opens ...
        ctx = open_rig(rig_cfg, mirror=cal.nominal if cal is not None else scene.mirror)
        rig = ctx.__enter__()  # a device that cannot be opened: DeviceError, no run started
        try:
            stop.check()  # ... or while it opened (closed again below)
            if start_paused:
                (out / "PAUSE").touch()
            eng = Engine(scene, plan, rig, log, scene_text=scene_text,
                         rig_text=rig_text_of(rig_cfg), options=opt, label=label,
                         start_events=[("calibration_forced", forced)] if forced else ())
            result = eng.run(resume=resume)
        except BaseException:
            try:
                ctx.__exit__(*sys.exc_info())
            except DeviceError:
                pass  # the run's own error is the one to report
            raise
        try:
            ctx.__exit__(None, None, None)
        except DeviceError as exc:
            # closing stops every motor; if that fails the operator must know, and the
            # run is not a clean pass whatever its frames say
            _event_after(log, result, opt, "close_failed", str(exc))
            if opt.progress is not None:
                opt.progress.write(f"warning: closing the rig failed: {exc}\n")
            result.exit_code = EXIT_DEVICE
        if mismatch is not None:
            _event_after(log, result, opt, "warning", mismatch)
        return result


def _event_after(log: RunLog, result: RunResult, opt: EngineOptions, kind: str, message: str) -> None:
    """An event logged after the run ended; a log that cannot take it (a storage fault) is a
    warning on the display and exit code 4 for a run that had nothing worse, never a traceback
    that hides the run's result."""
    try:
        log.event(result.run_id, kind, message)
    except StorageFault as exc:
        if opt.progress is not None:
            with contextlib.suppress(OSError, ValueError):
                opt.progress.write(f"warning: the {kind} event could not be logged: {exc}\n")
        if result.exit_code in (EXIT_OK, EXIT_FAILED):
            result.exit_code = EXIT_STORAGE
