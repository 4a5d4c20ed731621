"""The operator's displays of a run: the progress line and the "run N" announcement. Both
are displays of the event bus (:mod:`bench.run.events`): they may drop what they cannot show,
never stop or slow the run."""
from __future__ import annotations

import math
import time
from typing import Callable, TextIO

from bench.run import events as ev


def _hms(s: float) -> str:
    if not math.isfinite(s):
        return "--:--:--"
    s = int(round(s))
    return f"{s // 3600:02d}:{s // 60 % 60:02d}:{s % 60:02d}"


class Progress(ev.Display):
    """Plain-text progress on a stream: ``\\r`` updates on a TTY, a line per N frames otherwise.

    A stream that cannot take a write (closed, /dev/full, a vanished terminal) is dropped, with
    the reason kept in ``lost``; later updates are counted in ``dropped``."""

    name = "progress display"

    def __init__(self, stream: TextIO | None, every: int = 0):
        super().__init__()
        self.stream = stream
        self.tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self._every = every
        self.every = 1
        self.total = self.start_done = 0
        self.t0 = time.monotonic()
        self._last = 0.0
        self.worst = 0.0  # largest judged error so far (µrad)

    def _write(self, text: str) -> None:
        if self.stream is None:
            self.dropped += 1
            return
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError) as exc:
            self.stream, self.lost = None, f"{type(exc).__name__}: {exc}"
            self.dropped += 1

    def __call__(self, event: ev.Event) -> None:
        if isinstance(event, ev.FrameCompared):
            err = event.error_urad
            if err is not None and math.isfinite(err):
                self.worst = max(self.worst, abs(err))
            self.update(event.done, err, self.worst)
        elif isinstance(event, ev.RunStarted):
            self.total, self.start_done = event.planned, event.logged_before
            self.every = self._every or max(1, event.planned // 10)
            self.t0 = time.monotonic()
        elif isinstance(event, ev.Paused):
            self.note(f"paused: {event.hint}")
        elif isinstance(event, ev.Resumed):
            self.note("resumed")
        elif isinstance(event, ev.Warning):
            self.note(f"warning: {event.text}")
        elif isinstance(event, ev.Finished):
            r = event.result
            if r.status != "completed":
                self.note(f"run {r.run_id} aborted: {r.reason}")

    def update(self, done: int, err: float | None, worst: float) -> None:
        """Show ``done`` of the frames, the last frame's error and the worst so far (µrad)."""
        if self.stream is None:
            self.dropped += 1
            return
        now = time.monotonic()
        new = done - self.start_done
        left = (self.total - done) * (now - self.t0) / new if new > 0 else float("nan")
        e = "n/a" if err is None or not math.isfinite(err) else f"{err:.1f}"
        text = (f"{done}/{self.total} frames, {_hms(left)} left, "
                f"error {e} µrad (max {worst:.1f})")
        if self.tty:
            if now - self._last < 0.1 and done < self.total:
                return  # repaint at most 10 times a second
            self._last = now
            width = 24
            fill = int(width * done / self.total) if self.total else width
            self._write(f"\r[{'#' * fill}{'.' * (width - fill)}] {text}\x1b[K"
                        + ("\n" if done >= self.total else ""))
        elif done % self.every == 0 or done >= self.total:
            self._write(text + "\n")

    def note(self, text: str) -> None:
        """One line of text (pause, resume, abort) on its own line, off the progress bar."""
        self._write(("\n" if self.tty else "") + text + "\n")


class Announcer(ev.Display):
    """The operator's "run N: ..." line when a run starts or resumes (stdout in the CLI)."""

    name = "run announcement"

    def __init__(self, say: Callable[[str], None]):
        super().__init__()
        self.say = say

    def __call__(self, event: ev.Event) -> None:
        if not isinstance(event, ev.RunStarted) or self.lost is not None:
            return
        if event.resumed:
            text = (f"run {event.run_id}: resumed, {event.logged_before}/{event.planned} frames "
                    f"already logged, log {event.log_path}")
        else:
            text = f"run {event.run_id}: {event.scene}, {event.planned} frames, log {event.log_path}"
        try:
            self.say(text)
        except (OSError, ValueError) as exc:
            self.lost = f"{type(exc).__name__}: {exc}"
            self.dropped += 1
