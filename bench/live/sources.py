"""What a live-view server serves: this process's scan (:class:`ScanSource`, ``bench scan
--serve``) or a run log's runs, followed from another process (:class:`LogSource`, ``bench
serve``). No web library here (:mod:`bench.live.server` is the application)."""
from __future__ import annotations

from pathlib import Path

from bench.live.follow import LogFollower, reread_update, run_row
from bench.live.hub import Channel, LiveDisplay
from bench.run.control import Control

HTTP_DOOR = "http"
THIS_SCAN = 0  # the run id the scan's page asks for before the run has one (ids start at 1)


class ScanSource:
    """The scan this process runs: one channel fed by the run's event bus (:class:`LiveDisplay`),
    controlled through the run's :class:`~bench.run.control.Control` (the ``http`` door)."""

    def __init__(self, control: Control, out: Path):
        self.control_ = control
        self.the_channel = Channel()
        self.display = LiveDisplay(self.the_channel, run_row=run_row, reread=reread_update)
        self.reports_dir = Path(out) / "reports"

    def run_id(self) -> int | None:
        run = self.the_channel.state.run
        return None if run is None else int(run["id"])

    def _ours(self, run_id: int) -> bool:
        return run_id == THIS_SCAN or run_id == self.run_id()

    def channel(self, run_id: int) -> Channel | None:
        return self.the_channel if self._ours(run_id) else None

    def control(self, run_id: int, action: str) -> tuple[int, str]:
        if not self._ours(run_id):
            return 404, f"this server runs no run {run_id}"
        if self.the_channel.state.finished is not None:
            return 409, "the run has ended"
        c = self.control_
        if action == "pause":
            c.pause(HTTP_DOOR)
            return 200, "pausing after the frame in flight"
        if action == "resume":
            refused = c.resume(HTTP_DOOR)
            return (409, refused) if refused else (200, "resuming")
        c.stop("stopped from the live view")
        return 200, "stopping after the frame in flight"

    def runs(self) -> list[dict] | None:
        return None

    def default_run(self) -> int | None:
        rid = self.run_id()
        return THIS_SCAN if rid is None else rid

    def log_path(self, run_id: int) -> Path | None:
        run = self.the_channel.state.run
        if run is None or not self._ours(run_id):
            return None
        return Path(run["log_path"])

    def attach(self, loop) -> None:
        self.the_channel.attach(loop)

    def close(self) -> None:
        self.display.close()
        self.the_channel.close()


class LogSource:
    """A run log's runs: the list, each run's view (followed read-only), the file door."""

    def __init__(self, log_path: Path, out: Path | None = None, *, poll_s: float = 0.25):
        self.follower = LogFollower(Path(log_path), poll_s=poll_s)
        self.reports_dir = Path(out if out is not None else Path(log_path).parent) / "reports"

    def channel(self, run_id: int) -> Channel | None:
        return self.follower.channel(run_id)

    def control(self, run_id: int, action: str) -> tuple[int, str]:
        from bench.store.runlog import RunLog

        with RunLog(self.follower.log_path, readonly=True) as log:
            live = {rid for rid, _pid in log.live_runs()}
        if run_id not in live:
            return 409, f"run {run_id} is not running in a live process"
        ok, message = self.follower.door.act(action)
        return (200 if ok else 409), message

    def runs(self) -> list[dict] | None:
        return self.follower.runs()

    def default_run(self) -> int | None:
        return None

    def log_path(self, run_id: int) -> Path | None:
        return self.follower.log_path

    def attach(self, loop) -> None:
        self.follower.attach(loop)

    def start(self) -> None:
        self.follower.start()

    def close(self) -> None:
        self.follower.stop()
