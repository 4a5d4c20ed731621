"""The run log's schema: the frame columns, the tables and indexes (DDL), the schema version,
and what is checked on every open (SQLite's ``quick_check``; a newer schema refused, an older
one migrated step by step)."""
from __future__ import annotations

import re
import sqlite3

from bench.store.bus import BUS_TABLES
from bench.store.sweeps import SWEEP_TABLES
from bench.store.faults import RunLogError, Transaction, is_storage_error

# 1: runs, frames, samples, events; 2: + bus (a run's bus counts, per link and part) and
# traces (the bus trace files it wrote): bench.store.bus
SCHEMA_VERSION = 3
STATUSES = ("running", "completed", "aborted", "failed")

# Frame columns in table order (after run_id). Units: angles rad, errors µrad, ground km,
# times s (rig clock) except wall_time (Unix seconds).
SWEEP_COLUMNS = ("enc_along_urad", "enc_cross_urad", "enc_smear_urad",
                 "truth_along_urad", "truth_cross_urad", "truth_smear_urad")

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
    # continuous sweeps (schema 3; NULL for step-stare frames): per frame window, µrad
    *SWEEP_COLUMNS,
)

_INT_COLUMNS = {"repeat", "idx", "cmd_steps_ns", "cmd_steps_ew", "enc_counts_ns",
                "enc_counts_ew", "settle_ok"}

SCHEMA = f"""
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
{BUS_TABLES}
{SWEEP_TABLES}
CREATE INDEX IF NOT EXISTS samples_by_frame ON samples (run_id, repeat, idx);
CREATE INDEX IF NOT EXISTS events_by_run ON events (run_id);
"""

# every table and index the schema creates
OBJECTS = frozenset(re.findall(r"CREATE (?:TABLE|INDEX) IF NOT EXISTS (\w+)", SCHEMA))

FRAME_KEYS = frozenset(FRAME_COLUMNS)

def _v1_to_v2(db: sqlite3.Connection) -> None:
    """Schema 2 adds the bus counts and trace files of runs (bench.store.bus): the tables,
    empty (a run logged before has no counts: its report says so)."""
    for stmt in BUS_TABLES.split(";"):
        if stmt.strip():
            db.execute(stmt)


# schema version v -> the function that migrates a v log to v + 1 (in a transaction)
def _v2_to_v3(db: sqlite3.Connection) -> None:
    """Schema 3 adds the continuous sweeps: the frames' window columns (NULL for the frames
    logged before, which are step-stare) and the sample streams' table, empty."""
    have = {r[1] for r in db.execute("PRAGMA table_info(frames)")}
    for col in SWEEP_COLUMNS:
        if col not in have:
            db.execute(f"ALTER TABLE frames ADD COLUMN {col} REAL")
    for stmt in SWEEP_TABLES.split(";"):
        if stmt.strip():
            db.execute(stmt)


MIGRATIONS: dict = {1: _v1_to_v2, 2: _v2_to_v3}


def create(db: sqlite3.Connection) -> None:
    """Make the schema in a new file (or finish one whose creation was cut short)."""
    # The schema is made in one transaction and its last object is what we look for:
    # a process killed while creating it leaves all of it or none (or, from older
    # versions, a part that this re-run of IF NOT EXISTS completes).
    have = db.execute(
        "SELECT 1 FROM sqlite_master WHERE type = 'index' AND name = 'events_by_run'").fetchone()
    if have is None:
        db.executescript(
            "BEGIN IMMEDIATE;\n" + SCHEMA + "INSERT OR IGNORE INTO meta VALUES "
            f"('schema_version', '{SCHEMA_VERSION}');\nCOMMIT;\n")


def check_integrity(db: sqlite3.Connection, path) -> None:
    """``PRAGMA quick_check`` once per open: a damaged file (a torn or overwritten page) is
    refused, with the way to recover what it still holds."""
    try:
        rows = [r[0] for r in db.execute("PRAGMA quick_check(5)").fetchall()]
    except sqlite3.DatabaseError as exc:
        if getattr(exc, "sqlite_errorname", "") == "SQLITE_NOTADB" or is_storage_error(exc):
            raise  # not an SQLite file at all ("not a run log"), or its storage failed
        rows = [str(exc)]
    if rows != ["ok"]:
        db.close()
        raise RunLogError(
            f"damaged: SQLite's integrity check fails ({' '.join(rows[0].split())[:120]}); "
            f"no verdict can be "
            f"taken from it. Recover what it holds into a new log: sqlite3 {path} "
            f"'.recover' | sqlite3 recovered.sqlite (then report from recovered.sqlite)",
            str(path))


def check_schema_version(db: sqlite3.Connection, path, migrate: bool = True) -> int:
    """The log's schema version; a log from a newer scanbench is refused, never misread.
    (Older versions are migrated here, in one transaction, when the schema changes: each
    step of ``MIGRATIONS`` takes a log from its version to the next.)"""
    row = db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
    try:
        version = int(row[0]) if row is not None else SCHEMA_VERSION
    except ValueError:
        db.close()
        raise RunLogError(f"not a run log (schema_version {row[0]!r})", str(path)) from None
    if version > SCHEMA_VERSION:
        db.close()
        raise RunLogError(f"written by a newer scanbench (run log schema {version}); this one "
                          f"reads up to schema {SCHEMA_VERSION}: upgrade scanbench to read it",
                          str(path))
    if not migrate:  # read as it is (reports)
        return version
    for v in range(version, SCHEMA_VERSION):
        with Transaction(db):
            MIGRATIONS[v](db)
            db.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'", (str(v + 1),))
    return SCHEMA_VERSION
