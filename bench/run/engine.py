"""The run engine: a plan, an open rig and a run log in; moved axes, measured frames, events
and a result out. A state machine (:mod:`bench.run.state`) that publishes typed events
(:mod:`bench.run.events`) and takes pause, resume and stop through one door
(:mod:`bench.run.control`).

Per frame: command both axes, wait (polling both statuses on the rig's clock) until both
stand at their targets, apply the scene's settle rule (a fixed dwell; or encoder-stable
within N counts, with a timeout that logs an event and flags the frame), read both
encoders and the truth sensor, compare, and publish the frame: the run-log writer commits it
before the next frame is commanded. Frames the planner marks ``settle=False`` (inside an E/W
sweep row) are read as soon as the axes arrive: the drivers give no position-triggered
capture, so a sweep is stepped frame to frame without the settle rule rather than cruised
through. With a unidirectional approach (scene ``[scan] approach``) an axis whose move would
end against the approach direction (or whose arrival side is unknown, after homing) goes to
its overshoot point first, then both axes to the target: the gear backlash is then always
taken up on the same side. The frame's commanded steps are the target's; the run summary
counts the frames that needed the extra move.

Control (asked between frames, never inside one; a stop also while a move or homing runs):
a pause holds the run with the axes standing after the frame in flight; a stop stops the
axes and the run ends ``aborted`` (:attr:`Cause.STOPPED`). A device error stops every axis
(each in its own try) and aborts the run with the error text (:attr:`Cause.DEVICE`). A
storage fault (the log cannot be written: disk full, I/O error, read-only) stops every axis
first, then, best effort, marks the run aborted with the fault (folding the WAL back once if
even that small write does not fit) and logs an ``abort`` event; when the log cannot take
even that, the operator is told on stderr that it still says ``running`` and how to resume
it (:attr:`Cause.STORAGE`), never a traceback. A storage fault while an abort is recorded
keeps that abort's cause and adds itself to the reason. Any other exception is a bug: the
run ends ``failed`` where the log can record it, and the exception propagates.
``resume=RUN`` carries on run RUN, skipping the frames it logged.
"""
from __future__ import annotations

import math
import signal
import sqlite3
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, TextIO

from bench.analysis.compare import FrameColumns, summarize
from bench.analysis.verdict import Verdict, judge, needed_statistics
from bench.errors import StorageFault
from bench.run import events as ev
from bench.run import stop
from bench.run.control import FILE_DOOR, Control
from bench.run.result import Cause, RunResult, Timing
from bench.run.state import RunState, check_transition
from bench.run.motion import ROLES, FrameCycle, LostStepsAbort, Scales, StopRequested, truth_start_at
from bench.run.flyscan import SweepCycle
from bench.scene.motion import overshoot_steps
from bench.run.resume import busy_folder, open_resumed
from bench.store.runlog import RunBusy, RunLog, storage_fault
from bench.run.bus import bus_delta
from drivers.base import drain_retries, link_requests
from drivers.link import bus_counts
from timebase.clock import REAL_CLOCK
from drivers.errors import DeviceError

def _schedule(plan, todo, rows):
    """What the run does, in order: ("frame", frame) for each step-stare frame left to do;
    for a sweep, its plan order (:func:`bench.scene.sweep.schedule`) less the frames and the
    rows with nothing left to do."""
    if rows is None:
        return [("frame", f) for f in todo]
    from bench.scene.sweep import schedule

    left = {(f.repeat, f.index) for f in todo}
    frames = plan.frames
    return [(kind, item) for kind, item in schedule(plan, rows)
            if ((item.repeat, item.index) in left if kind == "frame" else
                any((frames[j].repeat, frames[j].index) in left for j in item.frames))]


# Ctrl-C, kill, a dropped terminal or ssh session, Ctrl-\\: each stops the axes and marks the
# run aborted (exit 130); none may kill the process with the axes moving.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)
S = RunState
SPEED_OFF_WARN = 0.001   # a sweep's E/W speed this far off the rate asked is warned about


@dataclass
class EngineOptions:
    """Engine tuning. Times in seconds of the rig clock unless said otherwise."""

    poll_s: float = 0.002            # status poll interval while axes move
    predict_moves: bool = True       # sleep through the predicted profile before polling
    predict_margin: float = 1.0      # ... for this fraction of it (1: poll when it should end)
    home_poll_s: float = 0.05        # status poll interval while homing (nothing to predict)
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


class Engine(FrameCycle, SweepCycle):
    """Runs one plan on one open rig, logging to one run log.

    ``displays`` are extra display subscribers of the event bus (the pytest plugin's
    recorder, a live view); ``control`` is the run's door (a new one on ``options.control_dir``
    by default), which the caller may keep to pause, resume or stop the run from another
    thread."""

    def __init__(self, scene, plan, rig, log: RunLog, *, scene_text: str, rig_text: str,
                 options: EngineOptions | None = None, label: str | None = None,
                 start_events=(), displays=(), control: Control | None = None):
        from bench.run.logwriter import RunLogWriter
        from bench.run.progress import Announcer, Progress

        self.scene, self.plan, self.rig, self.log = scene, plan, rig, log
        # (kind, message) events logged as the run starts or resumes (a forced calibration;
        # kind "warning": a warning, shown on the progress display too)
        self.start_events = list(start_events)
        # encoder angles go through the gimbal in their own frame (bench.analysis.compare): a
        # calibration's frames differ by its encoder-minus-commanded angle; uncalibrated, 0
        cal = getattr(scene, "calibration", None)
        self._enc_minus_cmd = getattr(cal, "encoder_minus_commanded", None) or (0.0, 0.0)
        self.scene_text, self.rig_text, self.label = scene_text, rig_text, label
        self.opt = options or EngineOptions()
        self.control = control if control is not None else Control(self.opt.control_dir)
        self.progress = Progress(self.opt.progress, self.opt.progress_every)
        shown: list[ev.Display] = [self.progress] if self.opt.progress is not None else []
        if self.opt.announce is not None:
            shown.append(Announcer(self.opt.announce))
        self.bus = ev.EventBus(writers=[RunLogWriter(log)], displays=[*shown, *displays])
        self.state = S.PREPARING
        self.cfg = rig.config
        self.scales = Scales(self.cfg)
        self.clock = rig.clock
        self.axes = [rig.axes[r] for r in ROLES]
        self.encoders = [rig.encoders[r] for r in ROLES]
        self.truth = getattr(rig, "truth", None)
        self._truth_at = truth_start_at(self.truth, self.cfg)
        self._devices = self.axes + self.encoders + ([self.truth] if self.truth is not None else [])
        self.timing = Timing()
        self._cpu = bool(self.opt.cpu_timing)
        if self._cpu:
            self.timing.cpu_s = self.timing.device_cpu_s = 0.0
        self._baseline = (0.0, 0.0)  # encoder minus commanded after homing, counts
        self._pos: tuple[int, int] | None = None  # where the axes stand (steps), when known
        # unidirectional approach: +1 / -1 (0: direct), overshoot steps per axis, and the
        # side each axis last arrived from (0: unknown, as after homing)
        self._sign = {"positive": 1, "negative": -1}.get(getattr(scene, "approach", "direct"), 0)
        self._arrived = (0, 0)
        self.approach_moves = 0
        if self._sign:
            self._overshoot = overshoot_steps(scene, self.cfg)
        self.run_id: int = 0  # 0 until the run is created or claimed (run ids start at 1)
        self._resumed_note: str | None = None  # the "resumed" event's text, on a resume
        self._frames_before = 0                # frames the run had logged before this process

    # -- states and events ---------------------------------------------------------------------
    def _to(self, new: RunState) -> None:
        old = self.state
        check_transition(old, new)
        self.state = new
        self.bus.publish(ev.StateChanged(self._safe_now(), old, new))

    def _publish(self, event: ev.Event) -> None:
        self.bus.publish(event)

    def _event(self, kind: str, message: str) -> None:
        """One of the run log's events (kind as the log names it), published."""
        t = self._safe_now()
        if kind in ("warning", "calibration_forced"):
            self._publish(ev.Warning(t, message, kind))
        elif kind == "fault":
            self._publish(ev.Fault(t, message))
        elif kind == "retry":
            self._publish(ev.Retry(t, message))
        else:
            self._publish(ev.Logged(t, kind, message))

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
            if self.timing.device_cpu_s is not None:
                self.timing.device_cpu_s += time.thread_time() - c

    def _sleep(self, dt: float) -> None:
        t = time.perf_counter()
        try:
            self.clock.sleep(dt)
        finally:
            self.timing.wait_s += time.perf_counter() - t

    def _now(self) -> float:
        return self.clock.now()

    def _safe_now(self) -> float | None:
        try:
            return self._now()
        except Exception:
            return None

    # -- the run -------------------------------------------------------------------------------
    def run(self, resume: int | None = None) -> RunResult:
        """Run (or resume) the plan; returns the result. Raises InputError before any motion.

        The stop signals are trapped from before the run is created in the log until after it
        is marked finished: a signal at any moment between gives a finished (aborted) run,
        never one left ``running``."""
        restore = self._trap_signals()
        try:
            result = self._run(resume)
        finally:
            restore()
        self.bus.publish(ev.Finished(self._safe_now(), result))
        result.dropped_updates = self.bus.dropped()
        return result

    def _run(self, resume: int | None) -> RunResult:
        self.plan.check_limits(self.cfg)  # whole plan, before the first move
        rows = self._sweep_rows()         # a sweep's rows, checked before the first move too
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
        rid = self.run_id
        todo = [f for f in frames if (f.repeat, f.index) not in done]
        self._frames_before = n_done = len(frames) - len(todo)
        self._publish(ev.RunStarted(self._safe_now(), rid, self.scene.name, len(frames), n_done,
                                    str(self.log.path), resume is not None))
        status: str = "completed"
        reason: str | None = None
        cause: Cause | None = None
        fault = None          # a StorageFault: the log could not be written (or read)
        fault_event = None    # a device fault's text, for its "fault" event
        requests0 = link_requests(self._devices)
        bus0 = bus_counts(self._devices)
        wall0 = time.perf_counter()
        cpu0 = time.thread_time()
        try:
            if self._resumed_note is not None:
                self._event("resumed", self._resumed_note)
            for kind, message in self.start_events:
                self._event(kind, message)
            for link, path in getattr(self.rig, "traces", {}).items():   # this part's trace files
                self.log.log_trace(rid, link, path, self._safe_now())
            self._check_stop()  # a stop recorded during start-up: before homing moves anything
            self._prepare(homing=resume is not None)
            planned = len(frames)
            t_prev = None      # a sweep row's first frame starts where the last frame ended
            schedule = _schedule(self.plan, todo, rows)
            for k, (kind, item) in enumerate(schedule):
                self._between_frames()
                if kind == "frame":
                    rec, samples, err = self._measure(item)
                    recs = [(rec, samples, err)]
                    t_prev = None
                else:           # a continuous-sweep row: its frames not logged before
                    nxt = schedule[k + 1] if k + 1 < len(schedule) else None
                    got = self._sweep_row(item, frames, t_prev,
                                          nxt[1] if nxt is not None and nxt[0] == "row" else None)
                    t_prev = got[-1]["t_read"]
                    recs = [(r, [], r.get("truth_err_urad", r.get("enc_err_urad"))) for r in got
                            if (r["repeat"], r["idx"]) not in done]
                for rec, samples, err in recs:
                    n_done += 1
                    t = time.perf_counter()
                    self._publish(ev.FrameCompared(rec["t_read"], rec["repeat"], rec["idx"], rec,
                                                   samples, err, n_done, planned))
                    self._log_retries()
                    self.timing.log_s += time.perf_counter() - t
                    self.timing.frames += 1
        except StopRequested as exc:
            status, reason, cause = "aborted", str(exc), Cause.STOPPED
            self._stopping()
        except KeyboardInterrupt:  # signals not trapped (not the main thread, or turned off)
            status, reason, cause = "aborted", "stopped by SIGINT", Cause.STOPPED
            self._stopping()
        except DeviceError as exc:
            status, reason, cause = "aborted", f"device fault: {exc}", Cause.DEVICE
            self._stopping()  # first: the motors must not wait for the log
            fault_event = str(exc)
        except LostStepsAbort as exc:
            status, reason, cause = "aborted", f"lost steps: {exc}", Cause.LOST_STEPS
            self._stopping()
        except BaseException as exc:
            self._stop_all()  # first, whatever it is: the motors must not wait for the log
            fault = self._storage_fault(exc)
            if fault is None:  # a bug: recorded where the log can take it, then raised
                self._failed(exc)
                raise
            status, reason, cause = "aborted", str(fault), Cause.STORAGE
            if self.state is not S.STOPPING:
                self._to(S.STOPPING)
        finally:
            self.timing.wall_s += time.perf_counter() - wall0
            if self.timing.cpu_s is not None:
                self.timing.cpu_s += time.thread_time() - cpu0
            for name, n in link_requests(self._devices).items():
                n0 = requests0.get(name)
                self.timing.link_requests[name] = None if n is None or n0 is None else n - n0
            self.timing.bus = bus_delta(bus0, bus_counts(self._devices))
        if fault is None:
            try:
                if self.timing.bus:    # this part's bus work (a resumed run adds its parts)
                    self.log.log_bus(rid, self.timing.bus)
                self._log_retries()
                if fault_event is not None:
                    self._event("fault", fault_event)
                for lost in self._lost_displays():  # the log keeps what the screen could not
                    self._event("warning", f"{lost}; the run went on")
                if reason is not None:  # the run did not complete: why
                    self._event("abort", reason)
                self.log.finish(rid, status, reason)
            except Exception as exc:  # noqa: BLE001 - only a storage fault is handled here
                fault = self._storage_fault(exc)
                if fault is None:
                    self._failed(exc)
                    raise
                if status == "completed":  # every frame is logged, but the run is not closed
                    status, reason, cause = "aborted", str(fault), Cause.STORAGE
                    self._stopping()  # standing already; a stop costs nothing
                else:  # the first cause is kept; the reason tells both
                    reason = f"{reason}; then {fault}"
        note = self._mark_aborted(reason or str(fault)) if fault is not None else None
        if note is not None:
            reason = f"{reason}; {note}"
        self._to(S.COMPLETED if status == "completed" else S.ABORTED)
        if note is not None and (self.opt.progress is None or self.progress.stream is None):
            # no display will show the abort, and the operator must still know
            self._say(f"run {rid} aborted: {reason}")
        return self.result(status, reason, cause)

    def _sweep_rows(self):
        """The rows of a continuous-sweep plan (None for step-stare), checked against the
        rig and its drivers before anything moves (InputError)."""
        if getattr(self.scene, "pattern", None) != "sweep":
            return None
        from bench.scene import sweep

        rows = sweep.plan_rows(self.plan)
        sweep.check_sampling(self.plan, rows)
        why = sweep.stepped_fallback(self.rig)
        if why is not None:
            self.start_events.append(("warning", why))
            return None
        held = sweep.held_note(self.plan, rows)
        if held is not None:
            self.start_events.append(("warning", held))
        q = getattr(self.axes[1], "quantize_speed", None)
        if q is not None and rows:
            off = max(abs(float(q(r.speed)) / r.speed - 1.0) for r in rows)
            if off > SPEED_OFF_WARN:
                self.start_events.append(("warning", (
                    f"the E/W drive runs the rows up to {100 * off:.2f} % off the rate asked "
                    f"({math.degrees(rows[0].rate):g} deg/s; its speed resolution): each row's "
                    f"windows follow the rate it runs (logged per row)")))
        return rows

    def _lost_displays(self) -> list[str]:
        """What each display that stopped showing the run said, for the log's warnings."""
        out = list(self.bus.lost)
        for d in self.bus.displays + self.bus.detached:
            if isinstance(d, ev.Display) and d.lost is not None:
                out.append(f"{getattr(d, 'name', type(d).__name__)} lost ({d.lost})")
        return out

    def _stopping(self) -> None:
        """Into ``stopping``, and stop every axis."""
        if self.state is not S.STOPPING:
            self._to(S.STOPPING)
        self._stop_all()

    def _failed(self, exc: BaseException) -> None:
        """A bug: the run marked failed where the log can take it (the exception goes on)."""
        try:
            if not self.state.final:
                self._to(S.FAILED)
            self.log.event(self.run_id, "error", f"{type(exc).__name__}: {exc}", t=self._safe_now())
            self.log.finish(self.run_id, "failed", f"{type(exc).__name__}: {exc}")
        except Exception as log_exc:  # noqa: BLE001 - the error itself is what to see
            self._say(f"run {self.run_id} failed ({type(exc).__name__}: {exc}); the log could "
                      f"not record it: {log_exc}")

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
        for attempt in (0, 1):   # the event is extra (the status holds the reason), but as
            try:                 # the status: a full WAL folded back, then once more
                if attempt:
                    self.log.checkpoint()
                self.log.event(self.run_id, "abort", reason, t=self._safe_now())
                break
            except Exception:  # noqa: BLE001 - best effort
                pass
        return None

    def _say(self, text: str) -> None:
        """A line for the operator on stderr (when the engine has no display to put it on)."""
        try:
            sys.stderr.write(text + "\n")
            sys.stderr.flush()
        except (OSError, ValueError, AttributeError):
            pass

    def result(self, status: str, reason: str | None, cause: Cause | None = None) -> RunResult:
        """Summarise the run's logged frames (all of them, across resumes) and judge them.

        A log that cannot be read back (a storage fault) gives no summary: the run fails with
        a storage cause (unless it already has one), counting the frames this engine knows
        were committed."""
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
            return RunResult(self.run_id, status, reason, {}, verdict, cause or Cause.STORAGE,
                             str(self.log.path), self._frames_before + self.timing.frames,
                             len(self.plan.frames), self.timing)
        summary = summarize(frames, ground=self.scene.sub_lon is not None, resumed=resumed,
                            want=sorted(needed_statistics(crit)))
        if self._sign:  # frames that needed an overshoot leg (this process's share of the run)
            summary["approach_moves"] = self.approach_moves
        verdict = judge(summary, crit, status=status, reason=reason)
        return RunResult(self.run_id, status, reason, summary, verdict, cause, str(self.log.path),
                         len(frames), len(self.plan.frames), self.timing)

    def _open_resumed(self, run_id: int, planned: int) -> set:
        """Check that run ``run_id`` may be resumed here, claim it; the keys it logged."""
        done, self._resumed_note = open_resumed(self.log, run_id, planned, plan=self.plan,
                                                scene_text=self.scene_text, cfg=self.cfg,
                                                rig_text=self.rig_text)
        self.run_id = run_id
        return done

    def _log_retries(self) -> None:
        """One "retry" event per request a driver re-sent since the last call: the faults the
        drivers absorbed do not stop the run, but the log shows every one."""
        for note in drain_retries(self._devices):
            self._event("retry", note)

    # -- control: the signals are one of the control's doors -----------------------------------
    def _trap_signals(self):
        if not self.opt.handle_signals or threading.current_thread() is not threading.main_thread():
            return lambda: None
        old = {}
        control = self.control

        def handler(signum, _frame):
            control.stop(f"stopped by {signal.Signals(signum).name}")

        for s in STOP_SIGNALS:
            old[s] = signal.signal(s, handler)
        if stop.requested is not None:  # recorded before this trap (start-up): taken over
            control.stop(f"stopped by {stop.requested}")

        def restore():
            for s, h in old.items():
                signal.signal(s, h)
        return restore

    def _check_stop(self) -> None:
        reason = self.control.stop_requested()
        if reason is not None:
            raise StopRequested(reason)

    def _stop_now(self) -> None:
        """Inside a move or a homing: a stop from a door other than the file is taken at
        once (an attribute read; the STOP file is looked at between frames)."""
        if self.control.stop_reason is not None:
            raise StopRequested(self.control.stop_reason)

    def _between_frames(self) -> None:
        self._check_stop()
        door = self.control.paused_by()
        if door is None:
            return
        c = self.control
        if door == FILE_DOOR:
            text = f"{Path(c.pause_file)} present; axes standing"
            hint = f"remove {Path(c.pause_file)} to resume, create {c.stop_file} to stop"
        else:
            text = f"paused by {door}; axes standing"
            hint = f"resume from {door}" + (f", or create {c.stop_file} to stop" if c.stop_file else "")
        self._to(S.PAUSED)
        self._publish(ev.Paused(self._safe_now(), door, text, hint))
        while c.paused_by() is not None:
            self._check_stop()
            self.opt.pause_clock.sleep(self.opt.pause_poll_s)
        self._check_stop()
        self._to(S.RUNNING)
        self._publish(ev.Resumed(self._safe_now(), door, f"{Path(c.pause_file)} removed"
                                 if door == FILE_DOOR else f"resumed from {door}"))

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
