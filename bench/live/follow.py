"""The run log followed from another process, and the cross-process door.

:class:`LogFollower` reads a run log read-only (it never writes to it): the runs, and for each
followed run the frames and events rows it has not read yet (by rowid), every ``poll_s``. It
publishes them on the run's :class:`~bench.live.hub.Channel` as the same updates the engine's
events make in-process. The state of a run in another process is read from the log and its
folder: ``homing`` until the homing's ``baseline`` event, ``paused`` after a ``pause`` event
with no ``resume`` after it, ``stopping`` while a STOP file waits, ``finished`` once the log
says so.

:class:`FileDoor` controls such a run through its folder's control files (the engine's
cross-process door, :mod:`bench.run.control`): pause creates ``PAUSE``, resume removes it (a
PAUSE file is level-triggered: while it exists the run stays paused), stop creates ``STOP``.
Files this door created are removed once the run has ended (a leftover one would refuse the
next scan in the folder).
"""
from __future__ import annotations

import contextlib
import os
import sqlite3
import threading
import time
from pathlib import Path
from urllib.parse import quote

from bench.live.hub import Channel
from bench.live.state import (FINAL_STATES, event_view, finished_view, frame_view, plan_view,
                              run_header)
from bench.store.runlog import FRAME_COLUMNS, RunLog

_FRAME_SQL = f"SELECT rowid, {', '.join(FRAME_COLUMNS)} FROM frames WHERE run_id = ? AND rowid > ? ORDER BY rowid"
_EVENT_SQL = ("SELECT rowid, t, wall_time, kind, message FROM events WHERE run_id = ? AND rowid > ? "
              "ORDER BY rowid")


def run_row(run_id: int, log_path) -> dict:
    """A run's row from its log, read-only."""
    with RunLog(Path(log_path), readonly=True) as log:
        return log.run(run_id)


def connect_readonly(path: Path) -> sqlite3.Connection:
    db = sqlite3.connect(f"file:{quote(str(Path(path).resolve()))}?mode=ro", uri=True,
                         isolation_level=None, timeout=5.0, check_same_thread=False)
    db.row_factory = sqlite3.Row
    return db


def reread_update(run_id: int, log_path) -> dict:
    """A ``reset`` update: the run's frames and events as the log has them now."""
    db = connect_readonly(Path(log_path))
    try:
        frames = [frame_view(dict(r)) for r in db.execute(_FRAME_SQL, (run_id, 0))]
        events = [event_view(r["kind"], r["message"], r["t"], r["wall_time"])
                  for r in db.execute(_EVENT_SQL, (run_id, 0))]
    finally:
        db.close()
    return {"type": "reset", "frames": frames, "events": events}


def verdict_of(log_path: Path, run_id: int) -> dict:
    """A finished run's verdict as the report judges it (read-only)."""
    from bench.report import collect

    with RunLog(log_path, readonly=True) as log:
        data = collect(log, run_id)
    run = data.run
    return finished_view(status=run["status"], reason=run["reason"],
                         verdict=data.verdict.to_dict(), frames_logged=len(data.frames),
                         frames_planned=int(run["planned_frames"] or 0),
                         line=data.verdict.line())


class _Followed:
    def __init__(self, run_id: int):
        self.run_id = run_id
        self.channel = Channel(run_id)
        self.frame_rowid = 0
        self.event_rowid = 0
        self.started = False
        self.done = False
        self.paused = False
        self.homed = False
        self.checked = 0.0  # when it was last checked that a live process runs it (monotonic)
        self.orphan = False


class LogFollower:
    """Follows one run log for a server in another process than the runs'."""

    def __init__(self, log_path: Path, *, poll_s: float = 0.25):
        self.log_path = Path(log_path)
        RunLog(self.log_path, readonly=True).close()  # a run log, sound (else InputError)
        self.poll_s = poll_s
        self.folder = self.log_path.parent
        self.door = FileDoor(self.folder)
        self._lock = threading.Lock()
        self._runs: dict[int, _Followed] = {}
        self._verdicts: dict[int, dict] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.loop = None

    # -- the run list -------------------------------------------------------------------------
    def runs(self) -> list[dict]:
        """The run list: scene, rig, start, status, verdict, frame counts (newest first)."""
        db = connect_readonly(self.log_path)
        try:
            rows = [dict(r) for r in db.execute(
                "SELECT r.id, r.scene_path, r.rig_path, r.label, r.planned_frames, r.start, r.stop, "
                "r.status, r.reason, (SELECT COUNT(*) FROM frames f WHERE f.run_id = r.id) AS done "
                "FROM runs r ORDER BY r.id DESC LIMIT 500")]
        finally:
            db.close()
        live = self.live_runs() if any(r["status"] == "running" for r in rows) else set()
        out = []
        for r in rows:
            head = run_header(r) | {"done": int(r["done"])}
            if r["status"] == "running" and r["id"] not in live:
                head["status"] = "running (no live process)"
            v = self._verdicts.get(r["id"])
            if v is None and r["status"] in FINAL_STATES:
                with contextlib.suppress(Exception):
                    v = self._verdicts[r["id"]] = verdict_of(self.log_path, r["id"])
            head["verdict"] = None if v is None or v["verdict"] is None else v["verdict"]["passed"]
            out.append(head)
        return out

    def live_runs(self) -> set[int]:
        """Runs a live process on this machine runs (the log's claims)."""
        with RunLog(self.log_path, readonly=True) as log:
            return {rid for rid, _pid in log.live_runs()}

    # -- a run's channel ---------------------------------------------------------------------
    def channel(self, run_id: int) -> Channel | None:
        """The run's channel (followed from now on), or None when the log has no such run."""
        with self._lock:
            f = self._runs.get(run_id)
            if f is None:
                try:
                    row = run_row(run_id, self.log_path)
                except Exception:  # noqa: BLE001 - no such run
                    return None
                f = self._runs[run_id] = _Followed(run_id)
                if self.loop is not None:
                    f.channel.attach(self.loop)
                f.channel.publish({"type": "run", "run": run_header(row) | {
                    "log_path": str(self.log_path)}, "plan": plan_view(row)})
                self._poll_one(f)
            return f.channel

    def is_live(self, run_id: int) -> bool:
        with self._lock:
            f = self._runs.get(run_id)
        return f is not None and not f.done

    def attach(self, loop) -> None:
        self.loop = loop
        with self._lock:
            for f in self._runs.values():
                f.channel.attach(loop)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._follow, name="run-log follower", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        with self._lock:
            for f in self._runs.values():
                f.channel.close()

    def _follow(self) -> None:
        while not self._stop.wait(self.poll_s):
            with self._lock:
                live = [f for f in self._runs.values() if not f.done]
                for f in live:
                    with contextlib.suppress(sqlite3.Error, OSError):
                        self._poll_one(f)

    def _poll_one(self, f: _Followed) -> None:
        rid = f.run_id
        db = connect_readonly(self.log_path)
        try:
            frames = [dict(r) for r in db.execute(_FRAME_SQL, (rid, f.frame_rowid))]
            events = [dict(r) for r in db.execute(_EVENT_SQL, (rid, f.event_rowid))]
            status = db.execute("SELECT status FROM runs WHERE id = ?", (rid,)).fetchone()[0]
        finally:
            db.close()
        ch = f.channel
        if events:
            f.event_rowid = events[-1]["rowid"]
            for e in events:
                if e["kind"] in ("baseline", "resumed"):
                    f.homed = True
                elif e["kind"] == "pause":
                    f.paused = True
                elif e["kind"] == "resume":
                    f.paused = False
            ch.publish({"type": "events", "events": [
                event_view(e["kind"], e["message"], e["t"], e["wall_time"]) for e in events]})
        if frames:
            f.frame_rowid = frames[-1]["rowid"]
            f.homed = True
            ch.publish({"type": "frames", "frames": [frame_view(r) for r in frames]})
        if status in FINAL_STATES:
            f.done = True
            self.door.release()
            ch.publish({"type": "finished", "finished": verdict_of(self.log_path, rid)})
            if ch.state.finished is not None:
                self._verdicts[rid] = ch.state.finished
            return
        if time.monotonic() - f.checked > 2.0:  # the log says running: is anyone running it?
            f.checked = time.monotonic()
            f.orphan = rid not in self.live_runs()
        if f.orphan:
            state = "stale: the log says running, but no live process runs it (resume it with bench scan --resume)"
        elif (self.folder / "STOP").exists():
            state = "stopping"
        elif f.paused or (self.folder / "PAUSE").exists():
            state = "paused"
        elif f.homed:
            state = "running"
        else:
            state = "homing"
        if state != ch.state.state:
            ch.publish({"type": "state", "state": state})


class FileDoor:
    """Pause, resume and stop a run in another process through its folder's control files."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.made: set[Path] = set()

    def act(self, action: str) -> tuple[bool, str]:
        pause, stop = self.folder / "PAUSE", self.folder / "STOP"
        if action == "pause":
            if not pause.exists():
                pause.touch()
                self.made.add(pause)
            return True, f"{pause} created: the run pauses after the frame in flight"
        if action == "resume":
            if pause.exists():
                pause.unlink()
                self.made.discard(pause)
                return True, f"{pause} removed: the run resumes (unless another door holds it)"
            return False, (f"no {pause}: the run is not paused by its PAUSE file (a pause from "
                           f"another door is released only there)")
        if action == "stop":
            if not stop.exists():
                stop.touch()
                self.made.add(stop)
            return True, f"{stop} created: the run stops after the frame in flight"
        return False, f"unknown action {action!r}"

    def release(self) -> None:
        """The run ended: remove the control files this door created."""
        for p in list(self.made):
            with contextlib.suppress(OSError):
                os.unlink(p)
            self.made.discard(p)

