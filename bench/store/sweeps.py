"""The sample streams of continuous sweeps in the run log (schema 3): one row of table
``sweep_rows`` per E/W row swept, its streams packed (little-endian float64 blobs: the
encoder stream as t, counts_ns, counts_ew, t_ns rows: ``t`` is the E/W encoder's sampling
time, ``t_ns`` the N/S encoder's, each its device's instant; the truth stream as t, x, y), so that a
full disk's log stays small and is written in one INSERT a row. A row re-swept after a resume
is a new ``pass`` of it; both are kept (nothing logged is lost), the report uses the last.

A mixin of :class:`bench.store.runlog.RunLog`: ``log_sweep_row`` / ``sweep_rows``. An older
log has no such table (its runs swept nothing): ``sweep_rows()`` is empty.
"""
from __future__ import annotations

import sqlite3
import time
from typing import TYPE_CHECKING

import numpy as np

from bench.store.faults import Transaction, guarded

if TYPE_CHECKING:
    from pathlib import Path

SWEEP_TABLES = """
CREATE TABLE IF NOT EXISTS sweep_rows (
    run_id INTEGER NOT NULL REFERENCES runs(id),
    repeat INTEGER NOT NULL,
    row INTEGER NOT NULL,
    pass INTEGER NOT NULL,
    wall_time REAL NOT NULL,
    t_row0 REAL NOT NULL,
    rate REAL NOT NULL,
    direction INTEGER NOT NULL,
    ew0 REAL NOT NULL,
    ns REAL NOT NULL,
    n_enc INTEGER NOT NULL,
    enc BLOB NOT NULL,
    n_truth INTEGER NOT NULL,
    truth BLOB,
    UNIQUE (run_id, repeat, row, pass)
);
"""

_F8 = np.dtype("<f8")


def pack(columns) -> tuple[int, bytes]:
    """Equal-length columns -> (n, blob of n rows of len(columns) float64, row-major)."""
    a = np.column_stack([np.asarray(c, dtype=_F8) for c in columns]) if len(columns[0]) else \
        np.empty((0, len(columns)), _F8)
    return int(a.shape[0]), a.astype(_F8, copy=False).tobytes()


def unpack(blob: bytes | None, n: int, width: int = 3) -> tuple[np.ndarray, ...] | None:
    """The columns of a :func:`pack` blob (None for a NULL blob)."""
    if blob is None:
        return None
    a = np.frombuffer(blob, dtype=_F8)
    if a.size != n * width:
        raise ValueError(f"sweep stream of {a.size} values is not {n} rows of {width}")
    a = a.reshape(n, width)
    return tuple(a[:, i].copy() for i in range(width))


class SweepRecords:
    """The sweep rows of runs (mixed into RunLog)."""

    path: "Path"

    @property
    def _conn(self) -> sqlite3.Connection:  # pragma: no cover - RunLog's
        raise NotImplementedError

    @guarded(lambda run_id, *a, **k: f"logging a sweep row of run {run_id}")
    def log_sweep_row(self, run_id: int, e) -> int:
        """Commit one swept row (a :class:`bench.run.events.RowSwept`); returns its pass."""
        n_enc, enc = pack(e.enc)
        n_tr, tr = pack(e.truth) if e.truth is not None else (0, None)
        with Transaction(self._conn):
            p = self._conn.execute("SELECT COALESCE(MAX(pass), -1) + 1 FROM sweep_rows WHERE "
                                   "run_id = ? AND repeat = ? AND row = ?",
                                   (int(run_id), int(e.repeat), int(e.row))).fetchone()[0]
            self._conn.execute("INSERT INTO sweep_rows VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                               (int(run_id), int(e.repeat), int(e.row), int(p), time.time(),
                                float(e.t_row0), float(e.rate), int(e.direction), float(e.ew0),
                                float(e.ns), n_enc, enc, n_tr, tr))
        return int(p)

    @guarded(lambda run_id, *a, **k: f"reading the sweep rows of run {run_id}")
    def sweep_rows(self, run_id: int, last_pass: bool = True) -> list[dict]:
        """The run's swept rows in order: ``{repeat, row, pass, t_row0, rate, direction, ew0,
        ns, enc: (t, counts_ns, counts_ew, t_ns), truth: (t, x, y) | None}``; with ``last_pass`` only
        each row's last pass."""
        try:
            rows = self._conn.execute(
                "SELECT repeat, row, pass, t_row0, rate, direction, ew0, ns, n_enc, enc, n_truth, "
                "truth FROM sweep_rows WHERE run_id = ? ORDER BY rowid", (int(run_id),)).fetchall()
        except sqlite3.OperationalError as exc:
            if "no such table" in str(exc):
                return []
            raise
        out = []
        for r in rows:
            out.append({"repeat": r[0], "row": r[1], "pass": r[2], "t_row0": r[3], "rate": r[4],
                        "direction": r[5], "ew0": r[6], "ns": r[7], "enc": unpack(r[9], r[8], 4),
                        "truth": unpack(r[11], r[10])})
        if last_pass:
            last = {}
            for d in out:
                last[(d["repeat"], d["row"])] = d
            out = [d for d in out if last[(d["repeat"], d["row"])] is d]
        return out
