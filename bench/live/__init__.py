"""The operator's live view: a run (or a log's runs) in a browser (``bench scan --serve``,
``bench serve --log``).

* :mod:`bench.live.state` — what a page shows, as JSON-ready dicts: a run's plan on the map,
  its frames, events, state and verdict; built from the engine's events or from the run log.
* :mod:`bench.live.hub` — the run's channel: updates serialised once, fanned out to viewers
  through bounded per-viewer queues; :class:`~bench.live.hub.LiveDisplay`, the event-bus
  display that only puts events into a bounded queue (drop and count when full) and leaves
  the work to its own sender thread.
* :mod:`bench.live.follow` — the run log followed from another process (read-only polling of
  new rows by rowid), and control through the run folder's PAUSE / STOP files.
* :mod:`bench.live.server` — the web application (Starlette, served by uvicorn, pushed with
  server-sent events); the only module that imports the web libraries (the ``[web]`` extra),
  and only when a command serves.
"""
