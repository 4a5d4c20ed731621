"""A run's channel to its viewers, and the event-bus display that feeds it.

The engine never waits for a viewer:

* :class:`LiveDisplay` is a display of the run's event bus (:mod:`bench.run.events`). On the
  engine thread it only puts the event into a bounded queue (``put_nowait``; full: the event is
  dropped and counted). Its own sender thread turns events into updates
  (:func:`bench.live.state.updates_of_event`), which the channel serialises once.
* :class:`Channel` applies each update to the run's :class:`~bench.live.state.LiveState` and
  serialises it to JSON once, then hands the text to the server's event loop, which offers it to
  every viewer's bounded queue. A viewer whose queue is full (a slow, stalled or vanished
  browser) loses its queued updates, counted, and is sent a fresh snapshot once it reads again.

When the display itself dropped events, the sender re-reads the run's frames and events from
the run log (committed before any display is called) and sends the whole view again.
"""
from __future__ import annotations

import asyncio
import json
import queue
import threading
import time
from typing import Any, Callable

from bench.live.state import LiveState, updates_of_event
from bench.run import events as ev

EVENT_QUEUE = 10000   # events the display holds for its sender thread
VIEWER_QUEUE = 512    # serialised updates a viewer's connection holds
BATCH_S = 0.1         # the sender's pace: what the engine queued goes out every 0.1 s at most
MERGED = {"frames": "frames", "events": "events"}  # update types whose lists are merged in a batch
RESYNC = object()     # a viewer's marker: send a fresh snapshot (it lost updates)
CLOSE = object()      # a viewer's marker: the channel is closed, end the stream


def dumps(obj: Any) -> str:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False, default=str)


class Viewer:
    """One connected page: a bounded queue of serialised updates (the loop's thread only)."""

    def __init__(self, maxsize: int = VIEWER_QUEUE):
        self.queue: asyncio.Queue = asyncio.Queue(maxsize)
        self.dropped = 0

    def offer(self, item) -> None:
        try:
            self.queue.put_nowait(item)
        except asyncio.QueueFull:
            n = 0
            while not self.queue.empty():  # what it holds is stale now: a snapshot replaces it
                if self.queue.get_nowait() is not RESYNC:
                    n += 1
            self.dropped += n + 1
            self.queue.put_nowait(RESYNC)


class Channel:
    """One run's view and its viewers. :meth:`publish` from any thread; the viewers live on
    the server's event loop (:meth:`attach` once it runs)."""

    def __init__(self, run_id: int | None = None):
        self.run_id = run_id
        self.lock = threading.Lock()
        self.state = LiveState()
        self.viewers: set[Viewer] = set()
        self.loop: asyncio.AbstractEventLoop | None = None
        self.closed = False
        self.published = 0

    def attach(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop

    def publish(self, update: dict) -> None:
        """Apply an update and push it, serialised once, to every viewer."""
        with self.lock:
            update["seq"] = self.state.seq + 1
            self.state.apply(update)
            text = dumps(update)
            self.published += 1
        self._to_loop(self._fanout, text)

    def snapshot(self) -> str:
        with self.lock:
            return dumps(self.state.snapshot())

    def close(self) -> None:
        """No more updates: every viewer's stream ends after what it holds."""
        self.closed = True
        self._to_loop(self._fanout, CLOSE)

    def _to_loop(self, fn, *args) -> None:
        loop = self.loop
        if loop is None or loop.is_closed():
            return
        try:
            loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # the loop closed meanwhile (the server stopped)
            pass

    def _fanout(self, item) -> None:
        for v in list(self.viewers):
            v.offer(item)

    def add_viewer(self) -> Viewer:  # on the loop
        v = Viewer()
        self.viewers.add(v)
        if self.closed:
            v.offer(CLOSE)
        return v

    def remove_viewer(self, v: Viewer) -> None:  # on the loop
        self.viewers.discard(v)

    def pending(self) -> int:
        """Updates the viewers still hold (to let them read the last one before stopping)."""
        return sum(v.queue.qsize() for v in list(self.viewers))


class LiveDisplay(ev.Display):
    """The live view's display of the run's event bus: bounded queue in, sender thread out."""

    name = "live view"

    def __init__(self, channel: Channel, *, run_row: Callable[[int, str], dict],
                 maxsize: int = EVENT_QUEUE, reread: Callable[[int, str], dict] | None = None,
                 batch_s: float = BATCH_S):
        super().__init__()
        self.batch_s = batch_s
        self.channel = channel
        self._run_row = run_row  # (run_id, log_path) -> the run's row of its log
        self.queue: queue.Queue = queue.Queue(maxsize)
        self._reread = reread  # (run_id, log_path) -> a "reset" update from the log
        self._seen_dropped = 0
        self._run: tuple[int, str] | None = None
        self._planner: threading.Thread | None = None
        self._thread = threading.Thread(target=self._send, name="live-view sender", daemon=True)
        self._thread.start()

    # -- the engine thread: never more than this --------------------------------------------
    def __call__(self, event: ev.Event) -> None:
        try:
            self.queue.put_nowait(event)
        except queue.Full:
            self.dropped += 1

    # -- the sender thread --------------------------------------------------------------------
    def _send(self) -> None:
        """Take what the engine queued, at most every ``batch_s``: consecutive frames (and
        events) go out as one update, so a fast scan costs the viewers ~10 updates a second,
        well within the 1 s a frame may take to reach the page."""
        done = False
        while not done:
            batch = [self.queue.get()]
            if batch[0] is not None:
                time.sleep(self.batch_s)
            while True:
                try:
                    batch.append(self.queue.get_nowait())
                except queue.Empty:
                    break
            if None in batch:
                done = True
                batch = batch[:batch.index(None)]
            try:
                for u in self._updates(batch):
                    self.channel.publish(u)
                if self.dropped != self._seen_dropped:
                    self._seen_dropped = self.dropped
                    self.channel.publish({"type": "dropped", "dropped": self.dropped})
                    if self._reread is not None and self._run is not None:
                        self.channel.publish(self._reread(*self._run))
            except Exception as exc:  # noqa: BLE001 - the view shows less; the run goes on
                self.lost = f"{type(exc).__name__}: {exc}"
                self.dropped += 1

    def _updates(self, events: list) -> list[dict]:
        out: list[dict] = []
        for event in events:
            if isinstance(event, ev.RunStarted):
                self._run = (event.run_id, event.log_path)
            for u in updates_of_event(event, self._run_row, self._plan_later):
                last = out[-1] if out else None
                if last is not None and last["type"] == u["type"] and u["type"] in MERGED:
                    last[MERGED[u["type"]]].extend(u[MERGED[u["type"]]])
                else:
                    out.append(u)
        return out

    def _plan_later(self, row: dict) -> None:
        """The plan for the map is worked out on a thread of its own (the planner takes tenths
        of a second): frames flow to the viewers meanwhile; the plan follows as an update."""
        from bench.live.state import plan_view

        def work() -> None:
            try:
                self.channel.publish({"type": "plan", "plan": plan_view(row)})
            except Exception as exc:  # noqa: BLE001 - the map is drawn without the plan
                self.lost = f"{type(exc).__name__}: {exc}"

        self._planner = threading.Thread(target=work, name="live-view plan", daemon=True)
        self._planner.start()
        return None

    def close(self, timeout: float = 5.0) -> None:
        """Send what is queued, then stop the sender thread (and the plan's)."""
        self.queue.put(None)
        self._thread.join(timeout)
        if self._planner is not None:
            self._planner.join(timeout)
