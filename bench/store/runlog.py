"""The run log: one SQLite file (standard-library sqlite3, WAL mode) holding runs, frames,
settle samples and events.

Durability: the database is in WAL mode with ``synchronous=NORMAL``; every frame is
committed in its own transaction by :meth:`RunLog.log_frame`, so a process killed at any
point loses at most the frame it was measuring (a committed WAL transaction survives the
death of the process; only an OS crash or power cut may lose the last few). Batch logging
(:meth:`RunLog.log_frames`) commits a whole batch at once and is the fast path: the caller
owns the flush policy and loses at most the batch in flight.

Storage faults become :class:`bench.errors.StorageFault` (exit code 4) and a failed
transaction is rolled back (:mod:`bench.store.faults`); the schema, its version and the checks
on open are :mod:`bench.store.schema`'s, the claims of a run by one live process
:mod:`bench.store.claims`'.

There is no lock file: SQLite's own locks die with the process, so a log left by a killed
run opens at once (WAL recovery happens on the next open).
"""
from __future__ import annotations

import hashlib
import importlib.metadata
import json
import platform
import sqlite3
import sys
import time
from pathlib import Path
from typing import Iterable, Mapping, Sequence

from bench.errors import StorageFault
from bench.store import schema
from bench.store.bus import BusRecords
from bench.store.sweeps import SweepRecords
from bench.store.claims import RunBusy, RunClaims, this_process
from bench.store.faults import (RunLogError, Transaction, guarded, is_storage_error, rollback,
                                storage_fault)
from bench.store.schema import FRAME_COLUMNS, FRAME_KEYS, SCHEMA_VERSION, STATUSES

# the log's public face: the writer and reader, its columns and schema version, its errors
__all__ = ["FRAME_COLUMNS", "SCHEMA_VERSION", "RunBusy", "RunLog", "RunLogError", "content_hash",
           "is_storage_error", "software_versions", "storage_fault"]

# WAL pages between automatic checkpoints (SQLite's default: 1000). A checkpoint runs inside
# the commit that crosses the mark and, with synchronous=NORMAL, syncs the WAL and the
# database file: a few ms every ~500 frames at the default (a frame's commit adds two pages to
# the WAL: the table's leaf and the UNIQUE index's). At 8000 pages (8 MB of WAL at most with
# PAGE_SIZE; the file is truncated back on close) the syncs come 8x less often. Durability is
# unchanged: every commit is in the WAL before log_frame returns.
WAL_AUTOCHECKPOINT_PAGES = 8000
# The page size of a new log (an existing one keeps its own). A commit appends each page it
# changed to the WAL whole and checksums it, so the per-frame commit's cost grows with the
# page: logging a full disk's frames one commit each (benchmarks/scan_bench.py's way), four
# rounds alternating the two on a 2-core VM gave medians of 12 900 frames/s at SQLite's
# default 4096 and 16 600 at 1024; batched logging barely changed (a frame row is ~450 bytes).
PAGE_SIZE = 1024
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


class RunLog(RunClaims, BusRecords, SweepRecords):
    """A run log in one SQLite file; ``RunLog(path)`` creates it (and its folder) if absent."""

    _db: sqlite3.Connection | None  # None once closed (or when opening for writing failed)

    def __init__(self, path: str | Path, *, synchronous: str = "NORMAL", readonly: bool = False):
        """Open (or create) the log. ``readonly``: open an existing log without writing to it
        (reports; a log on read-only storage, or one another process is writing), read as it
        is (no migration). Either way the file must pass SQLite's ``quick_check`` first: a
        damaged log is refused with how to recover it, never judged."""
        if synchronous.upper() not in ("NORMAL", "FULL"):
            raise RunLogError(f"synchronous must be NORMAL or FULL, not {synchronous!r}")
        self.path = Path(path)
        self.readonly = readonly
        self._me = this_process()  # who this log's claims name
        if readonly:
            self._db = _connect_readonly(self.path)
            self._db.row_factory = sqlite3.Row
            try:
                schema.check_integrity(self._db, self.path)
                names = {r[0] for r in self._db.execute(
                    "SELECT name FROM sqlite_master WHERE name NOT LIKE 'sqlite_%'")}
                if names - schema.OBJECTS or "runs" not in names:
                    raise RunLogError("not a run log" + (f" (it holds {sorted(names - schema.OBJECTS)[0]!r})"
                                                         if names - schema.OBJECTS else ""), str(self.path))
                self.schema_version = schema.check_schema_version(self._db, self.path, migrate=False)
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
            schema.check_integrity(self._db, self.path)
            # another program's SQLite file is refused before anything is written to it
            # (schema, journal mode); a subset of ours is a log whose creation was cut short
            names = {r[0] for r in self._db.execute(
                "SELECT name FROM sqlite_master WHERE name NOT LIKE 'sqlite_%'")}
            foreign = sorted(names - schema.OBJECTS)
            if foreign:
                raise RunLogError(f"not a run log (it holds {foreign[0]!r})", str(self.path))
            # a new file's page size (a no-op on an existing log): see PAGE_SIZE
            self._db.execute(f"PRAGMA page_size={PAGE_SIZE}")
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
        schema.create(self._db)
        self.schema_version = schema.check_schema_version(self._db, self.path)
        cols = ", ".join(("run_id",) + FRAME_COLUMNS)
        marks = ", ".join("?" * (len(FRAME_COLUMNS) + 1))
        # OR IGNORE + UNIQUE(run, repeat, idx): a resumed run logs each frame exactly once.
        self._frame_sql = f"INSERT OR IGNORE INTO frames ({cols}) VALUES ({marks})"

    @property
    def _conn(self) -> sqlite3.Connection:
        """The open connection (a closed log has none)."""
        assert self._db is not None, f"the run log {self.path} is closed"
        return self._db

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

    @guarded("checkpointing it")
    def checkpoint(self) -> None:
        """Fold the WAL into the main file and truncate it (``wal_checkpoint(TRUNCATE)``): after
        a write refused for want of space, the room a small write needs (marking a run aborted)
        may be had back this way. Raises StorageFault when even that cannot be done."""
        busy, _, _ = self._conn.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()
        if busy:
            raise StorageFault(self.path, "the WAL could not be checkpointed (another "
                                          "connection is reading it)", "checkpointing it")

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- runs ------------------------------------------------------------------------------
    @guarded("creating a run")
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
            cur = self._conn.execute(
                "INSERT INTO runs (scene_path, scene_hash, scene_text, rig_path, rig_text, "
                "versions, label, planned_frames, start, status) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, 'running')",
                (str(scene_path), content_hash(scene_text), scene_text, rig_path, rig_text,
                 json.dumps(vers, sort_keys=True), label, int(planned_frames),
                 time.time() if start is None else start))
            run_id = cur.lastrowid
            assert run_id is not None  # set by the INSERT
            if claim:
                self._write_claim(int(run_id))
        return int(run_id)

    @guarded(lambda run_id, *a, **k: f"reading run {run_id}")
    def run(self, run_id: int) -> dict:
        """The runs row of ``run_id`` as a dict (``versions`` decoded); RunLogError if absent."""
        row = self._conn.execute("SELECT * FROM runs WHERE id = ?", (int(run_id),)).fetchone()
        if row is None:
            raise RunLogError(f"{self.path}: no run {run_id}")
        out = dict(row)
        out["versions"] = json.loads(out["versions"])
        return out

    @guarded("reading the runs")
    def runs(self) -> list[dict]:
        """Every run, oldest first (without the scene and rig texts)."""
        rows = self._conn.execute(
            "SELECT id, scene_path, scene_hash, label, planned_frames, start, stop, status, "
            "reason FROM runs ORDER BY id").fetchall()
        return [dict(r) for r in rows]

    @guarded(lambda run_id, status, *a, **k: f"marking run {run_id} {status}")
    def set_status(self, run_id: int, status: str, reason: str | None = None,
                   stop: float | None = None) -> None:
        """Set a run's status (and reason); ``running`` clears the stop time."""
        if status not in STATUSES:
            raise RunLogError(f"status must be one of {', '.join(STATUSES)}, not {status!r}")
        self.run(run_id)  # raises if unknown
        stop_t = None if status == "running" else (time.time() if stop is None else stop)
        with self._tx():
            self._conn.execute("UPDATE runs SET status = ?, reason = ?, stop = ? WHERE id = ?",
                               (status, reason, stop_t, int(run_id)))

    def finish(self, run_id: int, status: str, reason: str | None = None) -> None:
        """End a run: ``completed``, ``aborted`` or ``failed``, with the reason."""
        if status == "running":
            raise RunLogError("finish() needs a final status, not 'running'")
        self.set_status(run_id, status, reason)

    # -- frames ----------------------------------------------------------------------------
    def _frame_row(self, run_id: int, rec: Mapping) -> tuple:
        if not FRAME_KEYS.issuperset(rec):
            unknown = set(rec) - FRAME_KEYS
            raise RunLogError(f"unknown frame field(s): {', '.join(sorted(unknown))}")
        return (int(run_id), *map(rec.get, FRAME_COLUMNS))

    def log_frame(self, run_id: int, rec: Mapping,
                  samples: Sequence[tuple[float, int, int]] = ()) -> bool:
        """Log one frame (and its settle samples ``(t, counts_ns, counts_ew)``) in its own
        transaction. Returns False if that (repeat, idx) was already logged for the run.

        The engine's path, once per frame. Without samples, the frame row is one INSERT in
        autocommit mode: one statement, its own transaction (SQLite takes the write lock and
        the read snapshot together at the statement's start, retrying both while the log is
        busy, as BEGIN IMMEDIATE does). With samples: the frame row and all its samples as
        one INSERT each (one multi-row statement for the samples, prepared once per count),
        in one BEGIN IMMEDIATE ... COMMIT."""
        row = self._frame_row(run_id, rec)
        db = self._db
        assert db is not None, f"the run log {self.path} is closed"
        try:
            if not samples and not db.in_transaction:   # (inside one, BEGIN below refuses)
                return db.execute(self._frame_sql, row).rowcount == 1
            values: list[float] = []
            if samples:
                rid, rep, idx = int(run_id), rec["repeat"], rec["idx"]
                for t, a, b in samples:
                    values += (rid, rep, idx, float(t), int(a), int(b))
            db.execute("BEGIN IMMEDIATE")
            try:
                new = db.execute(self._frame_sql, row).rowcount == 1
                if new and samples:
                    db.execute(_samples_sql(len(samples)), values)
                db.execute("COMMIT")
            except BaseException:
                rollback(db)
                raise
        except (sqlite3.OperationalError, OSError) as exc:  # disk full, I/O error, read-only
            fault = storage_fault(self.path, exc, f"logging frame {rec.get('idx')} repeat "
                                                  f"{rec.get('repeat')} of run {run_id}")
            if fault is None:
                raise
            raise fault from exc
        return new

    @guarded(lambda run_id, *a, **k: f"logging frames of run {run_id}")
    def log_frames(self, run_id: int, recs: Iterable[Mapping]) -> int:
        """Log many frames in one transaction (the fast path); returns how many were new."""
        rows = [self._frame_row(run_id, r) for r in recs]
        with self._tx():
            before = self._conn.total_changes
            self._conn.executemany(self._frame_sql, rows)
            return self._conn.total_changes - before

    @guarded(lambda run_id, *a, **k: f"logging frames of run {run_id}")
    def log_rows(self, run_id: int, rows: Iterable[Sequence]) -> int:
        """Fast path for tuples already in :data:`FRAME_COLUMNS` order; one transaction."""
        rid = int(run_id)
        with self._tx():
            before = self._conn.total_changes
            self._conn.executemany(self._frame_sql, ((rid, *r) for r in rows))
            return self._conn.total_changes - before

    @guarded(lambda run_id, *a, **k: f"reading the frames of run {run_id}")
    def frames(self, run_id: int, columns: Sequence[str] | None = None) -> list[dict]:
        """Frames of a run in the order they were logged, as dicts of ``columns`` (default all)."""
        cols = list(columns) if columns is not None else list(FRAME_COLUMNS)
        bad = set(cols) - set(FRAME_COLUMNS)
        if bad:
            raise RunLogError(f"unknown frame column(s): {', '.join(sorted(bad))}")
        have = self._frame_table_columns()
        sel = [c if c in have else f"NULL AS {c}" for c in cols]  # an older log read as it is
        rows = self._conn.execute(
            f"SELECT {', '.join(sel)} FROM frames WHERE run_id = ? ORDER BY rowid",
            (int(run_id),)).fetchall()
        return [dict(r) for r in rows]

    def _frame_table_columns(self) -> frozenset:
        """The frames table's columns in this file (a log of schema < 3 opened read-only has
        no sweep columns: they read as NULL)."""
        cached = getattr(self, "_frame_cols", None)
        if cached is None:
            cached = frozenset(r[1] for r in self._conn.execute("PRAGMA table_info(frames)"))
            self._frame_cols = cached
        return cached

    @guarded(lambda run_id, *a, **k: f"reading the frames of run {run_id}")
    def frame_count(self, run_id: int) -> int:
        """How many frames run ``run_id`` has logged."""
        return self._conn.execute("SELECT COUNT(*) FROM frames WHERE run_id = ?",
                                  (int(run_id),)).fetchone()[0]

    @guarded(lambda run_id, *a, **k: f"reading the frames of run {run_id}")
    def done_keys(self, run_id: int) -> set[tuple[int, int]]:
        """The (repeat, idx) pairs already logged for a run: what a resume skips."""
        rows = self._conn.execute("SELECT repeat, idx FROM frames WHERE run_id = ?",
                                  (int(run_id),)).fetchall()
        return {(r[0], r[1]) for r in rows}

    @guarded(lambda run_id, *a, **k: f"reading the samples of run {run_id}")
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
        return [tuple(r) for r in self._conn.execute(sql + " ORDER BY rowid", args).fetchall()]

    # -- events ----------------------------------------------------------------------------
    @guarded(lambda run_id, kind, *a, **k: f"logging a {kind} event of run {run_id}")
    def event(self, run_id: int, kind: str, message: str = "", t: float | None = None) -> None:
        """Record an event (fault, retry, pause, resume, abort...) at rig-clock time ``t`` (s)."""
        with self._tx():
            self._conn.execute("INSERT INTO events VALUES (?, ?, ?, ?, ?)",
                               (int(run_id), None if t is None else float(t), time.time(), str(kind), str(message)))

    @guarded(lambda run_id, *a, **k: f"reading the events of run {run_id}")
    def events(self, run_id: int, kind: str | None = None) -> list[dict]:
        """Events of a run, in order (optionally only one kind)."""
        sql = "SELECT t, wall_time, kind, message FROM events WHERE run_id = ?"
        args: list = [int(run_id)]
        if kind is not None:
            sql += " AND kind = ?"
            args.append(kind)
        return [dict(r) for r in self._conn.execute(sql + " ORDER BY rowid", args).fetchall()]

    # -- maintenance -----------------------------------------------------------------------
    @guarded("checking integrity")
    def integrity_check(self) -> str:
        """``PRAGMA integrity_check``: 'ok' when the file is sound."""
        return self._conn.execute("PRAGMA integrity_check").fetchone()[0]

    def _tx(self):
        return Transaction(self._conn)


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


