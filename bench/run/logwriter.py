"""The run-log writer: the event bus's synchronous writer (:mod:`bench.run.events`).

It commits each compared frame, with its settle samples, in one transaction, and writes the
events the run log keeps as rows. It never drops: what the log raises propagates into the
engine (a :class:`~bench.errors.StorageFault` aborts the run, axes stopped first)."""
from __future__ import annotations

import sqlite3

from bench.run import events as ev
from bench.store.runlog import RunLog, storage_fault


class RunLogWriter:
    name = "run log"

    def __init__(self, log: RunLog):
        self.log = log
        self.run_id = 0  # set by RunStarted

    def __call__(self, event: ev.Event) -> None:
        if type(event) is ev.FrameCompared:
            self._frame(event)
            return
        if type(event) is ev.RowSwept:
            self.log.log_sweep_row(self.run_id, event)
            return
        if type(event) is ev.RunStarted:
            self.run_id = event.run_id
            return
        kind = ev.log_kind(event)
        if kind is not None:
            self.log.event(self.run_id, kind, event.message, t=event.t)

    def _frame(self, e: ev.FrameCompared) -> None:
        """Commit one frame; the log's storage failing (or an SQLite error that says so from
        a log that does not translate it) is a StorageFault."""
        try:
            self.log.log_frame(self.run_id, e.record, e.samples)
        except sqlite3.OperationalError as exc:
            fault = storage_fault(self.log.path, exc, f"logging frame {e.index} repeat "
                                                      f"{e.repeat} of run {self.run_id}")
            if fault is None:
                raise
            raise fault from exc
