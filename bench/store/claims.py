"""Which process runs a run: a run is claimed by one live process at a time (host, pid and
process start time in the log's ``meta`` table), and the check and the claim are one write
transaction (architecture.md §4: ``--resume`` by one live process at a time)."""
from __future__ import annotations

import json
import os
import socket
from pathlib import Path
from typing import TYPE_CHECKING

from bench.store.faults import RunLogError, guarded

if TYPE_CHECKING:
    import sqlite3

    from bench.store.faults import Transaction


def process_started(pid: int) -> int | None:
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


def this_process() -> dict[str, str | int | None]:
    return {"host": socket.gethostname(), "pid": os.getpid(), "started": process_started(os.getpid())}


class RunBusy(RunLogError):
    """Another live process on this machine runs run ``run_id`` of this log."""

    def __init__(self, run_id: int, pid: int, path):
        self.run_id, self.pid = run_id, pid
        super().__init__(f"run {run_id} is still running in process {pid} on this machine; "
                         f"stop it first (touch {Path(path).parent / 'STOP'}) or let it end")


class RunClaims:
    """The claim methods of :class:`bench.store.runlog.RunLog` (its ``_db``, through ``_conn``,
    ``path``, ``_me`` and ``_tx``)."""

    if TYPE_CHECKING:  # what the claim methods use of RunLog, which defines them
        _db: sqlite3.Connection | None
        path: Path
        _me: dict[str, str | int | None]

        @property
        def _conn(self) -> sqlite3.Connection: ...

        def _tx(self) -> Transaction: ...

    # -- which process runs a run ------------------------------------------------------------
    @guarded(lambda run_id, *a, **k: f"claiming run {run_id}")
    def claim(self, run_id: int, *, status: str | None = None) -> None:
        """Record this process (host, pid, process start time) as the one running ``run_id``
        (and set the run's status to ``status``, when given), in one write transaction that
        first refuses (:class:`RunBusy`) while another live process runs any run of this log:
        the check and the claim are one step, so two resumes started together cannot both
        take the run (BEGIN IMMEDIATE holds the write lock from the check to the commit)."""
        with self._tx():
            self._refuse_live_runs()
            if status is not None:
                self._conn.execute("UPDATE runs SET status = ?, reason = NULL, stop = NULL "
                                   "WHERE id = ?", (status, int(run_id)))
            self._write_claim(int(run_id))

    def _write_claim(self, run_id: int) -> None:
        self._conn.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)",
                           (f"owner:{run_id}", json.dumps(self._me)))

    def _refuse_live_runs(self) -> None:
        for rid, pid in self.live_runs():
            raise RunBusy(rid, pid, self.path)

    @guarded("reading which runs are live")
    def live_runs(self) -> list[tuple[int, int]]:
        """(run id, pid) of each ``running`` run another live process on this machine owns."""
        out = []
        for (rid,) in self._conn.execute("SELECT id FROM runs WHERE status = 'running' ORDER BY id"):
            pid = self.live_owner(rid)
            if pid is not None:
                out.append((int(rid), pid))
        return out

    @guarded(lambda run_id, *a, **k: f"reading who runs run {run_id}")
    def live_owner(self, run_id: int) -> int | None:
        """The pid of another process on this machine that still runs ``run_id`` (it claimed
        the run and is alive: same pid and process start time, so a reused pid does not
        count), or None."""
        row = self._conn.execute("SELECT value FROM meta WHERE key = ?",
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
        return pid if process_started(pid) == started and started is not None else None
