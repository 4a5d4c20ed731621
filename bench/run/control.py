"""One door for pause, resume and stop (docs/architecture.md §1, "Running").

Every way an operator controls a run calls the same :class:`Control`: the signals (SIGINT,
SIGTERM, SIGHUP, SIGQUIT: stop), the control files in the output folder (``PAUSE``,
``STOP``: the door another process uses, e.g. ``bench serve``), the pytest plugin, and later
HTTP. The engine asks the control between frames (and while a move or a homing runs, for a
stop) and never inside a device transaction.

How the doors combine:

* **Stop wins.** A stop from any door ends the run, paused or not; the first stop's reason is
  the one recorded. A stop cannot be taken back.
* **The PAUSE file is level-triggered.** While ``<out>/PAUSE`` exists the run stays paused,
  whatever another door says: :meth:`Control.resume` from another door while the file exists
  is refused (it returns the reason, naming the file), because whoever created the file
  expects it to hold the run. Removing the file resumes a run the file paused.
* **A pause from another door** (plugin, HTTP) holds the run until a resume from any door
  other than the file; removing a PAUSE file does not resume it. Paused by both, the run
  resumes once both are released.
* Pause and resume are idempotent: a second pause while paused changes nothing.
"""
from __future__ import annotations

import os
import threading
from pathlib import Path

FILE_DOOR = "file"


class Control:
    """The run's control state, safe to call from any thread and from a signal handler."""

    def __init__(self, control_dir: Path | str | None = None):
        d = None if control_dir is None else Path(control_dir)
        self.stop_file = None if d is None else str(d / "STOP")
        self.pause_file = None if d is None else str(d / "PAUSE")
        self._lock = threading.Lock()
        self.stop_reason: str | None = None  # set once, by the first stop
        self._held_by: str | None = None     # the door of a pause other than the file's

    # -- the doors --------------------------------------------------------------------------
    def stop(self, reason: str) -> None:
        """Stop the run (the first reason is kept). Safe in a signal handler: no lock is
        taken (a second Ctrl-C inside the first one's handler must not deadlock), one
        attribute is set; the engine polls it."""
        if self.stop_reason is None:
            self.stop_reason = reason

    def pause(self, door: str) -> None:
        """Hold the run after the frame in flight, until :meth:`resume` from any door."""
        with self._lock:
            if self._held_by is None:
                self._held_by = door

    def resume(self, door: str) -> str | None:
        """Release a pause. Returns None when the run may go on, else why it stays paused (a
        PAUSE file present: level-triggered, only removing the file releases it)."""
        with self._lock:
            self._held_by = None
        if self.file_paused():
            return f"{self.pause_file} is present: the run stays paused until it is removed"
        return None

    # -- what the engine asks ---------------------------------------------------------------
    def file_stopped(self) -> bool:
        return self.stop_file is not None and os.path.exists(self.stop_file)

    def file_paused(self) -> bool:
        return self.pause_file is not None and os.path.exists(self.pause_file)

    def stop_requested(self) -> str | None:
        """The reason of a stop from any door (the STOP file's too), else None."""
        if self.stop_reason is None and self.file_stopped():
            self.stop(f"stopped by STOP file {self.stop_file}")
        return self.stop_reason

    def paused_by(self) -> str | None:
        """The door holding the run (``"file"`` for the PAUSE file), else None."""
        if self.file_paused():
            return FILE_DOOR
        return self._held_by
