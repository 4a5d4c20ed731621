"""The run log: one SQLite file (standard-library sqlite3, WAL mode) holding runs, frames,
settle samples and events.

Durability: the database is in WAL mode with ``synchronous=NORMAL``; every frame is
committed in its own transaction by :meth:`RunLog.log_frame`, so a process killed at any
point loses at most the frame it was measuring (a committed WAL transaction survives the
death of the process; only an OS crash or power cut may lose the last few). Batch logging
(:meth:`RunLog.log_frames`) commits a whole batch at once and is the fast path: the caller
owns the flush policy and loses at most the batch in flight.

Storage faults: SQLite saying the disk is full, an I/O error, a read-only database or a file
it cannot open (``sqlite3.OperationalError``), and an ``OSError`` from the file system, become
:class:`bench.errors.StorageFault` (exit code 4), one line naming the log file and the reason.
A transaction that fails is rolled back (when SQLite has not already done so): what was
committed before it stays.

There is no lock file: SQLite's own locks die with the process, so a log left by a killed
run opens at once (WAL recovery happens on the next open).
"""
from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import json
import os
import platform
import re
import resource
import socket
import sqlite3
import sys
import time
from pathlib import Path
from typing import Iterable, Mapping, Sequence

from bench.errors import InputError, StorageFault

SCHEMA_VERSION = 1

# Frame columns in table order (after run_id). Units: angles rad, errors µrad, ground km,
# times s (rig clock) except wall_time (Unix seconds).
FRAME_COLUMNS: tuple[str, ...] = (
    "repeat", "idx", "kind",
    "target_ew", "target_ns",
    "cmd_beta", "cmd_alpha", "cmd_steps_ns", "cmd_steps_ew",
    "enc_counts_ns", "enc_counts_ew", "enc_beta", "enc_alpha",
    "truth_ew", "truth_ns",
    "pred_los_x", "pred_los_y", "pred_los_z",
    "enc_los_x", "enc_los_y", "enc_los_z",
    "meas_los_x", "meas_los_y", "meas_los_z",
    "enc_err_urad", "enc_err_ew_urad", "enc_err_ns_urad",
    "truth_err_urad", "truth_err_ew_urad", "truth_err_ns_urad",
    "enc_ground_km", "truth_ground_km",
    "rotation_err_urad",
    "lost_steps_ns", "lost_steps_ew",
    "settle_s", "settle_ok",
    "t_start", "t_moved", "t_read", "wall_time",
)

_INT_COLUMNS = {"repeat", "idx", "cmd_steps_ns", "cmd_steps_ew", "enc_counts_ns",
                "enc_counts_ew", "settle_ok"}

_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    scene_path TEXT NOT NULL,
    scene_hash TEXT NOT NULL,
    scene_text TEXT NOT NULL,
    rig_path TEXT,
    rig_text TEXT NOT NULL,
    versions TEXT NOT NULL,
    label TEXT,
    planned_frames INTEGER NOT NULL DEFAULT 0,
    start REAL NOT NULL,
    stop REAL,
    status TEXT NOT NULL CHECK (status IN ('running', 'completed', 'aborted', 'failed')),
    reason TEXT
);
CREATE TABLE IF NOT EXISTS frames (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    {", ".join(c + (" INTEGER" if c in _INT_COLUMNS else (" TEXT" if c == "kind" else " REAL"))
               for c in FRAME_COLUMNS)},
    UNIQUE (run_id, repeat, idx)
);
CREATE TABLE IF NOT EXISTS samples (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    repeat INTEGER NOT NULL,
    idx INTEGER NOT NULL,
    t REAL NOT NULL,
    counts_ns INTEGER NOT NULL,
    counts_ew INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS events (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    t REAL,
    wall_time REAL NOT NULL,
    kind TEXT NOT NULL,
    message TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS samples_by_frame ON samples (run_id, repeat, idx);
CREATE INDEX IF NOT EXISTS events_by_run ON events (run_id);
"""

# every table and index the schema creates
_OBJECTS = frozenset(re.findall(r"CREATE (?:TABLE|INDEX) IF NOT EXISTS (\w+)", _SCHEMA))

_FRAME_KEYS = frozenset(FRAME_COLUMNS)
# WAL pages between automatic checkpoints (SQLite's default: 1000). A checkpoint runs inside
# the commit that crosses the mark and, with synchronous=NORMAL, syncs the WAL and the
# database file: a few ms every ~250 frames at the default. At 8000 pages (32 MB of WAL at
# most; the file is truncated back on close) the syncs come 8x less often. Durability is
# unchanged: every commit is in the WAL before log_frame returns.
WAL_AUTOCHECKPOINT_PAGES = 8000
_SAMPLE_ROW = "(?, ?, ?, ?, ?, ?)"
_SAMPLES_SQL: dict[int, str] = {}


def _samples_sql(n: int) -> str:
    """One INSERT of ``n`` sample rows (the text is the statement cache's key: one per ``n``)."""
    sql = _SAMPLES_SQL.get(n)
    if sql is None:
        if n > 150:    # SQLite's 999 host parameters at most in older builds: 6 per row
            return "INSERT INTO samples VALUES " + ", ".join([_SAMPLE_ROW] * n)
        sql = _SAMPLES_SQL[n] = "INSERT INTO samples VALUES " + ", ".join([_SAMPLE_ROW] * n)
    return sql


STATUSES = ("running", "completed", "aborted", "failed")
_VERSIONED = ("scanbench", "numpy", "pymodbus", "python-can", "canopen")


def software_versions() -> dict[str, str]:
    """Versions of the bench and its protocol libraries (from package metadata, no imports)."""
    out = {}
    for dist in _VERSIONED:
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "not installed"
    out["python"] = platform.python_version()
    out["platform"] = f"{sys.platform}-{platform.machine()}"
    return out


def content_hash(text: str) -> str:
    """SHA-256 (hex) of a text as UTF-8: identifies a scene's content."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


# SQLite's primary result codes that mean the storage failed (the extended codes are these
# followed by "_...": SQLITE_IOERR_WRITE, SQLITE_READONLY_DBMOVED, ...), and the texts SQLite
# gives for them (an error raised without a code, as by a test or a wrapper, has only its text)
_STORAGE_CODES = ("SQLITE_FULL", "SQLITE_IOERR", "SQLITE_READONLY", "SQLITE_CANTOPEN")
_STORAGE_TEXTS = ("database or disk is full", "disk i/o error", "readonly database",
                  "unable to open database file")


def is_storage_error(exc: BaseException) -> bool:
    """True for the errors that mean the log's storage failed: an ``OSError``, or an SQLite
    error saying full, I/O error, read-only or cannot open."""
    if isinstance(exc, StorageFault):
        return True
    if isinstance(exc, OSError):
        return True
    if not isinstance(exc, sqlite3.OperationalError):
        return False
    name = getattr(exc, "sqlite_errorname", None)
    if name:
        return any(name == c or name.startswith(c + "_") for c in _STORAGE_CODES)
    text = str(exc).lower()
    return any(t in text for t in _STORAGE_TEXTS)


def storage_fault(path, exc: BaseException, doing: str | None = None) -> StorageFault | None:
    """The :class:`StorageFault` for ``exc`` raised while ``doing`` something to the log at
    ``path`` (``exc`` itself if it is one), or None when ``exc`` is not a storage error."""
    if isinstance(exc, StorageFault):
        return exc
    if not is_storage_error(exc):
        return None
    if isinstance(exc, OSError):
        reason = exc.strerror or str(exc)
        if exc.filename is not None and str(exc.filename) != str(path):
            reason += f" ({exc.filename})"
    else:
        reason = str(exc)
    return StorageFault(path, reason, doing, _space_hint(Path(path)))


def _space_hint(path: Path) -> str:
    """What the file system says about the log's folder, when that explains a fault: read-only,
    or no space left. Empty when it says nothing useful (or cannot be asked)."""
    try:
        st = os.statvfs(path.parent)
    except OSError:
        return ""
    if st.f_flag & os.ST_RDONLY:
        return "; the file system is mounted read-only"
    if st.f_bavail == 0:
        return "; no space left on the file system"
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY:  # `ulimit -f`: a write past it fails with EFBIG
        sizes = [os.stat(f).st_size for f in (path, Path(f"{path}-wal")) if f.exists()]
        if sizes and max(sizes) + 65536 >= limit:
            return f"; the log reached this process's file size limit (ulimit -f: {limit} bytes)"
    return ""


def _guarded(doing):
    """A RunLog method whose storage errors become :class:`StorageFault` naming the log file
    and what it was doing: ``doing``, or ``doing(*args, **kw)`` (the method's own arguments,
    called only on a fault)."""
    def wrap(fn):
        @functools.wraps(fn)
        def method(self, *args, **kw):
            try:
                return fn(self, *args, **kw)
            except (sqlite3.OperationalError, OSError) as exc:
                what = doing(*args, **kw) if callable(doing) else doing
                fault = storage_fault(self.path, exc, what)
                if fault is None:
                    raise
                raise fault from exc
        return method
    return wrap


def _rollback(db: sqlite3.Connection) -> None:
    """Roll back the open transaction, if SQLite has not already (it does by itself after some
    errors: disk full, I/O error); a rollback that fails cannot hide the error that caused it."""
    if db.in_transaction:
        try:
            db.execute("ROLLBACK")
        except sqlite3.Error:
            pass


class RunLogError(InputError):
    """Bad use of the run log (unknown run id, status, frame field) or a file that is not one."""


class RunLog:
    """A run log in one SQLite file; ``RunLog(path)`` creates it (and its folder) if absent."""

    def __init__(self, path: str | Path, *, synchronous: str = "NORMAL", readonly: bool = False):
        """Open (or create) the log. ``readonly``: open an existing log without writing to it
        (reports; a log on read-only storage, or one another process is writing), read as it
        is (no migration). Either way the file must pass SQLite's ``quick_check`` first: a
        damaged log is refused with how to recover it, never judged."""
        if synchronous.upper() not in ("NORMAL", "FULL"):
            raise RunLogError(f"synchronous must be NORMAL or FULL, not {synchronous!r}")
        self.path = Path(path)
        self.readonly = readonly
        self._me = _this_process()  # who this log's claims name
        if readonly:
            self._db = _connect_readonly(self.path)
            self._db.row_factory = sqlite3.Row
            try:
                self._check_integrity()
                names = {r[0] for r in self._db.execute(
                    "SELECT name FROM sqlite_master WHERE name NOT LIKE 'sqlite_%'")}
                if names - _OBJECTS or "runs" not in names:
                    raise RunLogError("not a run log" + (f" (it holds {sorted(names - _OBJECTS)[0]!r})"
                                                         if names - _OBJECTS else ""), str(self.path))
                self.schema_version = self._check_schema_version(migrate=False)
            except sqlite3.DatabaseError as exc:
                self._db.close()
                fault = storage_fault(self.path, exc, "opening it for reading")
                if fault is not None:  # an I/O error reading it: not the file's content
                    raise fault from exc
                raise RunLogError(f"not a run log ({exc})", str(self.path)) from None
            except RunLogError:
                self._db.close()
                raise
            return
        self._db = None
        try:
            self._open(synchronous)
        except (sqlite3.OperationalError, OSError) as exc:  # disk full, read-only, cannot open
            fault = storage_fault(self.path, exc, "opening it for writing")
            if fault is None:
                raise
            if self._db is not None:
                self._db.close()
                self._db = None
            raise fault from exc

    def _open(self, synchronous: str) -> None:
        """Open for writing: the folder, the file, WAL mode, the schema (made or migrated)."""
        if self.path.exists() and not self.path.is_file():  # a folder, a device: not a log
            raise RunLogError("not a run log (not a regular file)", str(self.path))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # isolation_level=None: we issue BEGIN/COMMIT ourselves, so a transaction is exactly
        # what we say it is (one frame, or one batch).
        self._db = sqlite3.connect(str(self.path), isolation_level=None, timeout=10.0,
                                   check_same_thread=False)
        self._db.row_factory = sqlite3.Row
        try:
            self._check_integrity()
            # another program's SQLite file is refused before anything is written to it
            # (schema, journal mode); a subset of ours is a log whose creation was cut short
            names = {r[0] for r in self._db.execute(
                "SELECT name FROM sqlite_master WHERE name NOT LIKE 'sqlite_%'")}
            foreign = sorted(names - _OBJECTS)
            if foreign:
                raise RunLogError(f"not a run log (it holds {foreign[0]!r})", str(self.path))
            mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        except sqlite3.DatabaseError as exc:
            self._db.close()
            if is_storage_error(exc):
                raise  # a StorageFault (the caller's): not the file's content
            raise RunLogError(f"not a run log ({exc})", str(self.path)) from None
        except RunLogError:
            self._db.close()
            raise
        if mode.lower() != "wal":
            self._db.close()
            raise RunLogError(f"cannot switch to WAL mode (got {mode!r})", str(self.path))
        self._db.execute(f"PRAGMA synchronous={synchronous.upper()}")
        self._db.execute(f"PRAGMA wal_autocheckpoint={WAL_AUTOCHECKPOINT_PAGES}")
        self._db.execute("PRAGMA foreign_keys=ON")
        # Only a new file is written to on open, so opening a log another process is
        # writing to (a live run, for `bench report`) never waits for its lock.
        # The schema is made in one transaction and its last object is what we look for:
        # a process killed while creating it leaves all of it or none (or, from older
        # versions, a part that this re-run of IF NOT EXISTS completes).
        have = self._db.execute(
            "SELECT 1 FROM sqlite_master WHERE type = 'index' AND name = 'events_by_run'").fetchone()
        if have is None:
            self._db.executescript(
                "BEGIN IMMEDIATE;\n" + _SCHEMA + "INSERT OR IGNORE INTO meta VALUES "
                f"('schema_version', '{SCHEMA_VERSION}');\nCOMMIT;\n")
        self.schema_version = self._check_schema_version()
        cols = ", ".join(("run_id",) + FRAME_COLUMNS)
        marks = ", ".join("?" * (len(FRAME_COLUMNS) + 1))
        # OR IGNORE + UNIQUE(run, repeat, idx): a resumed run logs each frame exactly once.
        self._frame_sql = f"INSERT OR IGNORE INTO frames ({cols}) VALUES ({marks})"

    def _check_integrity(self) -> None:
        """``PRAGMA quick_check`` once per open: a damaged file (a torn or overwritten page) is
        refused, with the way to recover what it still holds."""
        try:
            rows = [r[0] for r in self._db.execute("PRAGMA quick_check(5)").fetchall()]
        except sqlite3.DatabaseError as exc:
            if getattr(exc, "sqlite_errorname", "") == "SQLITE_NOTADB" or is_storage_error(exc):
                raise  # not an SQLite file at all ("not a run log"), or its storage failed
            rows = [str(exc)]
        if rows != ["ok"]:
            self._db.close()
            raise RunLogError(
                f"damaged: SQLite's integrity check fails ({' '.join(rows[0].split())[:120]}); "
                f"no verdict can be "
                f"taken from it. Recover what it holds into a new log: sqlite3 {self.path} "
                f"'.recover' | sqlite3 recovered.sqlite (then report from recovered.sqlite)",
                str(self.path))

    def _check_schema_version(self, migrate: bool = True) -> int:
        """The log's schema version; a log from a newer scanbench is refused, never misread.
        (Older versions are migrated here, in one transaction, when the schema changes: each
        step of ``_MIGRATIONS`` takes a log from its version to the next.)"""
        row = self._db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        try:
            version = int(row[0]) if row is not None else SCHEMA_VERSION
        except ValueError:
            self._db.close()
            raise RunLogError(f"not a run log (schema_version {row[0]!r})", str(self.path)) from None
        if version > SCHEMA_VERSION:
            self._db.close()
            raise RunLogError(f"written by a newer scanbench (run log schema {version}); this one "
                              f"reads up to schema {SCHEMA_VERSION}: upgrade scanbench to read it",
                              str(self.path))
        if not migrate:  # read as it is (reports)
            return version
        for v in range(version, SCHEMA_VERSION):
            with self._tx():
                _MIGRATIONS[v](self._db)
                self._db.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'",
                                 (str(v + 1),))
        return SCHEMA_VERSION

    # -- lifecycle -----------------------------------------------------------------------
    def close(self) -> None:
        """Close the database (a checkpoint folds the WAL back into the main file)."""
        if self._db is not None:
            try:
                if not self.readonly:
                    self._db.execute("PRAGMA wal_checkpoint(PASSIVE)")
            except sqlite3.Error:
                pass  # a checkpoint is an optimisation; the WAL is still valid
            self._db.close()
            self._db = None

    @_guarded("checkpointing it")
    def checkpoint(self) -> None:
        """Fold the WAL into the main file and truncate it (``wal_checkpoint(TRUNCATE)``): after
        a write refused for want of space, the room a small write needs (marking a run aborted)
        may be had back this way. Raises StorageFault when even that cannot be done."""
        busy, _, _ = self._db.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()
        if busy:
            raise StorageFault(self.path, "the WAL could not be checkpointed (another "
                                          "connection is reading it)", "checkpointing it")

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- runs ------------------------------------------------------------------------------
    @_guarded("creating a run")
    def start_run(self, *, scene_path: str, scene_text: str, rig_text: str,
                  rig_path: str | None = None, planned_frames: int = 0,
                  label: str | None = None, versions: Mapping[str, str] | None = None,
                  start: float | None = None, claim: bool = False) -> int:
        """Record a new run (status ``running``) and return its id. With ``claim``, in the same
        transaction: refuse (:class:`RunBusy`) while another live process runs a run of this
        log, and record this process as the new run's owner, so that two scans started at once
        into one folder cannot both start."""
        vers = dict(versions) if versions is not None else software_versions()
        with self._tx():
            if claim:
                self._refuse_live_runs()
            cur = self._db.execute(
                "INSERT INTO runs (scene_path, scene_hash, scene_text, rig_path, rig_text, "
                "versions, label, planned_frames, start, status) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, 'running')",
                (str(scene_path), content_hash(scene_text), scene_text, rig_path, rig_text,
                 json.dumps(vers, sort_keys=True), label, int(planned_frames),
                 time.time() if start is None else start))
            if claim:
                self._write_claim(int(cur.lastrowid))
        return int(cur.lastrowid)

    @_guarded(lambda run_id, *a, **k: f"reading run {run_id}")
    def run(self, run_id: int) -> dict:
        """The runs row of ``run_id`` as a dict (``versions`` decoded); RunLogError if absent."""
        row = self._db.execute("SELECT * FROM runs WHERE id = ?", (int(run_id),)).fetchone()
        if row is None:
            raise RunLogError(f"{self.path}: no run {run_id}")
        out = dict(row)
        out["versions"] = json.loads(out["versions"])
        return out

    @_guarded("reading the runs")
    def runs(self) -> list[dict]:
        """Every run, oldest first (without the scene and rig texts)."""
        rows = self._db.execute(
            "SELECT id, scene_path, scene_hash, label, planned_frames, start, stop, status, "
            "reason FROM runs ORDER BY id").fetchall()
        return [dict(r) for r in rows]

    @_guarded(lambda run_id, status, *a, **k: f"marking run {run_id} {status}")
    def set_status(self, run_id: int, status: str, reason: str | None = None,
                   stop: float | None = None) -> None:
        """Set a run's status (and reason); ``running`` clears the stop time."""
        if status not in STATUSES:
            raise RunLogError(f"status must be one of {', '.join(STATUSES)}, not {status!r}")
        self.run(run_id)  # raises if unknown
        stop_t = None if status == "running" else (time.time() if stop is None else stop)
        with self._tx():
            self._db.execute("UPDATE runs SET status = ?, reason = ?, stop = ? WHERE id = ?",
                             (status, reason, stop_t, int(run_id)))

    def finish(self, run_id: int, status: str, reason: str | None = None) -> None:
        """End a run: ``completed``, ``aborted`` or ``failed``, with the reason."""
        if status == "running":
            raise RunLogError("finish() needs a final status, not 'running'")
        self.set_status(run_id, status, reason)

    # -- frames ----------------------------------------------------------------------------
    def _frame_row(self, run_id: int, rec: Mapping) -> tuple:
        if not _FRAME_KEYS.issuperset(rec.keys()):
            unknown = set(rec) - _FRAME_KEYS
            raise RunLogError(f"unknown frame field(s): {', '.join(sorted(unknown))}")
        return (int(run_id), *map(rec.get, FRAME_COLUMNS))

    def log_frame(self, run_id: int, rec: Mapping,
                  samples: Sequence[tuple[float, int, int]] = ()) -> bool:
        """Log one frame (and its settle samples ``(t, counts_ns, counts_ew)``) in its own
        transaction. Returns False if that (repeat, idx) was already logged for the run.

        The engine's path, once per frame: the frame row and all its samples go in as one
        INSERT each (one multi-row statement for the samples, prepared once per count), in
        one BEGIN IMMEDIATE ... COMMIT."""
        row = self._frame_row(run_id, rec)
        db = self._db
        if samples:
            rid, rep, idx = int(run_id), rec["repeat"], rec["idx"]
            values = []
            for t, a, b in samples:
                values += (rid, rep, idx, float(t), int(a), int(b))
        try:
            db.execute("BEGIN IMMEDIATE")
            try:
                new = db.execute(self._frame_sql, row).rowcount == 1
                if new and samples:
                    db.execute(_samples_sql(len(samples)), values)
                db.execute("COMMIT")
            except BaseException:
                _rollback(db)
                raise
        except (sqlite3.OperationalError, OSError) as exc:  # disk full, I/O error, read-only
            fault = storage_fault(self.path, exc, f"logging frame {rec.get('idx')} repeat "
                                                  f"{rec.get('repeat')} of run {run_id}")
            if fault is None:
                raise
            raise fault from exc
        return new

    @_guarded(lambda run_id, *a, **k: f"logging frames of run {run_id}")
    def log_frames(self, run_id: int, recs: Iterable[Mapping]) -> int:
        """Log many frames in one transaction (the fast path); returns how many were new."""
        rows = [self._frame_row(run_id, r) for r in recs]
        with self._tx():
            before = self._db.total_changes
            self._db.executemany(self._frame_sql, rows)
            return self._db.total_changes - before

    @_guarded(lambda run_id, *a, **k: f"logging frames of run {run_id}")
    def log_rows(self, run_id: int, rows: Iterable[Sequence]) -> int:
        """Fast path for tuples already in :data:`FRAME_COLUMNS` order; one transaction."""
        rid = int(run_id)
        with self._tx():
            before = self._db.total_changes
            self._db.executemany(self._frame_sql, ((rid, *r) for r in rows))
            return self._db.total_changes - before

    @_guarded(lambda run_id, *a, **k: f"reading the frames of run {run_id}")
    def frames(self, run_id: int, columns: Sequence[str] | None = None) -> list[dict]:
        """Frames of a run in the order they were logged, as dicts of ``columns`` (default all)."""
        cols = list(columns) if columns is not None else list(FRAME_COLUMNS)
        bad = set(cols) - set(FRAME_COLUMNS)
        if bad:
            raise RunLogError(f"unknown frame column(s): {', '.join(sorted(bad))}")
        rows = self._db.execute(
            f"SELECT {', '.join(cols)} FROM frames WHERE run_id = ? ORDER BY rowid",
            (int(run_id),)).fetchall()
        return [dict(r) for r in rows]

    @_guarded(lambda run_id, *a, **k: f"reading the frames of run {run_id}")
    def frame_count(self, run_id: int) -> int:
        """How many frames run ``run_id`` has logged."""
        return self._db.execute("SELECT COUNT(*) FROM frames WHERE run_id = ?",
                                (int(run_id),)).fetchone()[0]

    @_guarded(lambda run_id, *a, **k: f"reading the frames of run {run_id}")
    def done_keys(self, run_id: int) -> set[tuple[int, int]]:
        """The (repeat, idx) pairs already logged for a run: what a resume skips."""
        rows = self._db.execute("SELECT repeat, idx FROM frames WHERE run_id = ?",
                                (int(run_id),)).fetchall()
        return {(r[0], r[1]) for r in rows}

    @_guarded(lambda run_id, *a, **k: f"reading the samples of run {run_id}")
    def samples(self, run_id: int, repeat: int | None = None,
                idx: int | None = None) -> list[tuple[int, int, float, int, int]]:
        """Settle samples ``(repeat, idx, t, counts_ns, counts_ew)`` of a run (or one frame)."""
        sql = "SELECT repeat, idx, t, counts_ns, counts_ew FROM samples WHERE run_id = ?"
        args: list = [int(run_id)]
        if repeat is not None:
            sql += " AND repeat = ?"
            args.append(int(repeat))
        if idx is not None:
            sql += " AND idx = ?"
            args.append(int(idx))
        return [tuple(r) for r in self._db.execute(sql + " ORDER BY rowid", args).fetchall()]

    # -- events ----------------------------------------------------------------------------
    @_guarded(lambda run_id, kind, *a, **k: f"logging a {kind} event of run {run_id}")
    def event(self, run_id: int, kind: str, message: str = "", t: float | None = None) -> None:
        """Record an event (fault, retry, pause, resume, abort...) at rig-clock time ``t`` (s)."""
        with self._tx():
            self._db.execute("INSERT INTO events VALUES (?, ?, ?, ?, ?)",
                             (int(run_id), None if t is None else float(t), time.time(), str(kind), str(message)))

    @_guarded(lambda run_id, *a, **k: f"reading the events of run {run_id}")
    def events(self, run_id: int, kind: str | None = None) -> list[dict]:
        """Events of a run, in order (optionally only one kind)."""
        sql = "SELECT t, wall_time, kind, message FROM events WHERE run_id = ?"
        args: list = [int(run_id)]
        if kind is not None:
            sql += " AND kind = ?"
            args.append(kind)
        return [dict(r) for r in self._db.execute(sql + " ORDER BY rowid", args).fetchall()]

    # -- maintenance -----------------------------------------------------------------------
    @_guarded("checking integrity")
    def integrity_check(self) -> str:
        """``PRAGMA integrity_check``: 'ok' when the file is sound."""
        return self._db.execute("PRAGMA integrity_check").fetchone()[0]

    # -- which process runs a run ------------------------------------------------------------
    @_guarded(lambda run_id, *a, **k: f"claiming run {run_id}")
    def claim(self, run_id: int, *, status: str | None = None) -> None:
        """Record this process (host, pid, process start time) as the one running ``run_id``
        (and set the run's status to ``status``, when given), in one write transaction that
        first refuses (:class:`RunBusy`) while another live process runs any run of this log:
        the check and the claim are one step, so two resumes started together cannot both
        take the run (BEGIN IMMEDIATE holds the write lock from the check to the commit)."""
        with self._tx():
            self._refuse_live_runs()
            if status is not None:
                self._db.execute("UPDATE runs SET status = ?, reason = NULL, stop = NULL "
                                 "WHERE id = ?", (status, int(run_id)))
            self._write_claim(int(run_id))

    def _write_claim(self, run_id: int) -> None:
        self._db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)",
                         (f"owner:{run_id}", json.dumps(self._me)))

    def _refuse_live_runs(self) -> None:
        for rid, pid in self.live_runs():
            raise RunBusy(rid, pid, self.path)

    @_guarded("reading which runs are live")
    def live_runs(self) -> list[tuple[int, int]]:
        """(run id, pid) of each ``running`` run another live process on this machine owns."""
        out = []
        for (rid,) in self._db.execute("SELECT id FROM runs WHERE status = 'running' ORDER BY id"):
            pid = self.live_owner(rid)
            if pid is not None:
                out.append((int(rid), pid))
        return out

    @_guarded(lambda run_id, *a, **k: f"reading who runs run {run_id}")
    def live_owner(self, run_id: int) -> int | None:
        """The pid of another process on this machine that still runs ``run_id`` (it claimed
        the run and is alive: same pid and process start time, so a reused pid does not
        count), or None."""
        row = self._db.execute("SELECT value FROM meta WHERE key = ?",
                               (f"owner:{int(run_id)}",)).fetchone()
        if row is None:
            return None
        try:
            owner = json.loads(row[0])
            host, pid, started = owner["host"], int(owner["pid"]), owner["started"]
        except (ValueError, KeyError, TypeError):
            return None
        if host != self._me["host"] or (pid == self._me["pid"] and started == self._me["started"]):
            return None
        return pid if _process_started(pid) == started and started is not None else None

    def _tx(self):
        return _Transaction(self._db)


def _process_started(pid: int) -> int | None:
    """Start time of process ``pid`` in clock ticks since boot (/proc), None if it is gone
    (no such process, or a zombie: dead, only not yet reaped by its parent)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # fields 3 (state) and 22 (start time), counted after the command name, which may itself
    # hold spaces and parentheses
    fields = stat[stat.rindex(")") + 2:].split()
    if fields[0] in ("Z", "X"):
        return None
    return int(fields[19])


# schema version v -> the function that migrates a v log to v + 1 (in a transaction)
_MIGRATIONS: dict = {}


def _connect_readonly(path: Path) -> sqlite3.Connection:
    """A connection that never writes: ``mode=ro``; where even the WAL index cannot be made
    (read-only storage), ``immutable=1`` (the file is taken as it stands: what a run on
    read-only storage is)."""
    from urllib.parse import quote

    if not path.is_file():
        raise RunLogError("no such run log", str(path))
    base = f"file:{quote(str(path.resolve()))}"
    for query in ("mode=ro", "mode=ro&immutable=1"):
        db = sqlite3.connect(f"{base}?{query}", uri=True, isolation_level=None, timeout=10.0,
                             check_same_thread=False)
        try:
            db.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()
            return db
        except sqlite3.OperationalError:
            db.close()
        except sqlite3.DatabaseError:  # not a database at all: the caller's check says so
            return db
    raise RunLogError("cannot be opened for reading", str(path))


class RunBusy(RunLogError):
    """Another live process on this machine runs run ``run_id`` of this log."""

    def __init__(self, run_id: int, pid: int, path):
        self.run_id, self.pid = run_id, pid
        super().__init__(f"run {run_id} is still running in process {pid} on this machine; "
                         f"stop it first (touch {Path(path).parent / 'STOP'}) or let it end")


def _this_process() -> dict:
    return {"host": socket.gethostname(), "pid": os.getpid(), "started": _process_started(os.getpid())}


class _Transaction:
    """BEGIN IMMEDIATE ... COMMIT, rolled back on error (so a failure never half-logs)."""

    def __init__(self, db: sqlite3.Connection):
        self.db = db

    def __enter__(self):
        self.db.execute("BEGIN IMMEDIATE")
        return self.db

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            try:
                self.db.execute("COMMIT")
            except BaseException:
                _rollback(self.db)  # a COMMIT that fails (disk full) may leave it open
                raise
        else:
            _rollback(self.db)
        return False
