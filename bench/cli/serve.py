"""``bench serve [--log DB] [--out DIR] [--bind HOST:PORT] [--allow-remote] [--token TOKEN]``:
a run log's runs in a browser, until Ctrl-C or SIGTERM; and the serving side of ``bench scan
--serve`` (:func:`scan_served`).

Prints one line on stderr, ``live view: http://127.0.0.1:PORT/?token=...``: the page at that
URL (with the token) may pause, resume and stop a run in progress, through the run folder's
PAUSE and STOP files when the run is another process's; without the token it is read-only.
Listens on 127.0.0.1 on a free port unless ``--bind`` says otherwise; an address other than a
loopback one also needs ``--allow-remote`` and prints a warning. Finished runs' reports are
rendered on first request into ``<out>/reports/<run>/`` (``--out``: the log's folder by
default), the only folder files are served from. Needs the ``[web]`` extra.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path


def add_serving_arguments(p, *, scan: bool) -> None:
    p.add_argument("--bind", metavar="HOST:PORT", default=None,
                   help="address to listen on (default: 127.0.0.1 on a free port)")
    p.add_argument("--allow-remote", action="store_true",
                   help="allow a --bind address other than a loopback one (the page and its "
                        "control are then reachable from other machines)")
    p.add_argument("--token", metavar="TOKEN", default=None,
                   help="the token that control requests must carry (default: a new random one"
                        + (" for this run)" if scan else ")"))


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "serve", help="serve a run log's runs in a browser: the list, reports, the live view",
        description="Serve a run log in a browser until Ctrl-C: the run list, each finished "
                    "run's report, and the live view of a run in progress in another process "
                    "(paused and stopped through its folder's PAUSE and STOP files).")
    p.add_argument("--log", metavar="DB", default="runs/runlog.sqlite",
                   help="run log (default: runs/runlog.sqlite)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="where reports are rendered, in reports/<run>/ (default: the log's folder)")
    add_serving_arguments(p, scan=False)
    p.set_defaults(func=handle)


def _web():
    try:
        from bench.live import server
    except ModuleNotFoundError as exc:
        from bench.errors import InputError

        raise InputError(f"serving needs the web extra (pip install 'scanbench[web]'): "
                         f"{exc.name} is not installed", "--serve") from None
    return server


def _wait_for_stop() -> None:
    """Until Ctrl-C (KeyboardInterrupt) or SIGTERM / SIGHUP / SIGQUIT (recorded by the CLI).
    Serving ends that way normally: the signal is taken here, not turned into exit 130."""
    from bench.run import stop

    try:
        while stop.requested is None:
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    stop.clear()


def handle(args) -> int:
    from bench.errors import InputError
    from bench.live.sources import LogSource

    server_mod = _web()
    host, port = server_mod.parse_bind(args.bind, allow_remote=args.allow_remote)
    log = Path(args.log)
    if not log.is_file():
        raise InputError("no such run log", str(log))
    source = LogSource(log, Path(args.out) if args.out else None)
    server = server_mod.LiveServer(source, host=host, port=port, token=args.token,
                                   title=f"bench serve {log}")
    source.start()
    try:
        server.start()
        server.announce(sys.stderr)
        _wait_for_stop()
    finally:
        source.close()
        server.stop()
    return 0


def scan_served(args, run, ended):
    """``bench scan --serve``: the run (``run(displays=, control=)`` -> RunResult) with its live
    view; ``ended(result)`` is called when the run ends, and the result returned once the final
    state is pushed (``--linger``: after Ctrl-C or SIGTERM)."""
    from bench.live.sources import ScanSource
    from bench.run.control import Control

    server_mod = _web()
    host, port = server_mod.parse_bind(args.bind, allow_remote=args.allow_remote)
    control = Control(Path(args.out))
    source = ScanSource(control, Path(args.out))
    server = server_mod.LiveServer(source, host=host, port=port, token=args.token,
                                   title="bench scan: live view")
    try:
        server.start()
        server.announce(sys.stderr)
        result = run(displays=[source.display], control=control)
        source.display.close()  # every event sent to the channel: the final state is pushed
        ended(result)
        if args.linger:
            sys.stderr.write(f"live view: still serving {server.url} until Ctrl-C\n")
            _wait_for_stop()
        else:  # let the viewers take the last update (at most 2 s), then stop
            end = time.monotonic() + 2.0
            while source.the_channel.pending() and time.monotonic() < end:
                time.sleep(0.02)
    finally:
        source.close()
        time.sleep(0.1)
        server.stop()
    return result
