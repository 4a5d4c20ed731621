"""The live view's web application: Starlette, served by uvicorn on its own thread, updates
pushed with server-sent events (sse-starlette). The only module of the bench that imports the
web libraries (the ``[web]`` extra), imported only by a command that serves.

Routes (``RUN`` is a run id):

====================================  ===============================================================
``GET /``                             the live view of the scan (``bench scan --serve``), or the run
                                      list (``bench serve``)
``GET /run/RUN``                      the live view of a run
``GET /api/runs``                     the run list as JSON (``bench serve``)
``GET /api/run/RUN/snapshot``         the run's whole view as JSON
``GET /api/run/RUN/stream``           server-sent events: the snapshot, then every update
``POST /api/run/RUN/control``         ``{"action": "pause" | "resume" | "stop", "token": ...}``
``GET /reports/RUN/FILE``             a finished run's report file, rendered on first request into
                                      ``<out>/reports/RUN/`` (the only folder files are served from)
``GET /static/FILE``                  the page's script and style, and Plotly's script from its package
====================================  ===============================================================

GET never changes a run's state (rendering a report writes only its cache folder); control is a
POST carrying the token (header ``X-Bench-Token`` or the JSON body's ``token``); a page without
the token is read-only. Every page is sent with a Content-Security-Policy of ``'self'``: nothing
is loaded from outside the machine.
"""
from __future__ import annotations

import asyncio
import contextlib
import hmac
import html
import ipaddress
import json
import secrets
import socket
import sys
import threading
import time
from pathlib import Path
from typing import Protocol

import uvicorn
from sse_starlette.sse import EventSourceResponse
from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import FileResponse, HTMLResponse, RedirectResponse, Response
from starlette.routing import Route

from bench.errors import InputError
from bench.live.hub import CLOSE, RESYNC, Channel, dumps
from bench.live.state import FINAL_STATES

STATIC = Path(__file__).resolve().parent / "static"
CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
       "img-src 'self' data: blob:; connect-src 'self'; font-src 'self' data:; "
       "frame-ancestors 'none'; base-uri 'none'; form-action 'none'")
SECURITY_HEADERS = {"Content-Security-Policy": CSP, "X-Content-Type-Options": "nosniff",
                    "Referrer-Policy": "no-referrer", "Cache-Control": "no-store"}
ACTIONS = ("pause", "resume", "stop")


def plotly_js() -> Path:
    """Plotly's script, as shipped inside the plotly Python package."""
    import plotly  # type: ignore[import-untyped]  # only its shipped script is used

    return Path(plotly.__file__).resolve().parent / "package_data" / "plotly.min.js"


def new_token() -> str:
    return secrets.token_urlsafe(18)


def parse_bind(text: str | None, *, allow_remote: bool) -> tuple[str, int]:
    """``HOST:PORT`` (``[v6]:PORT``; port 0 or none: a free one) -> (host, port). Only a
    loopback address unless ``allow_remote`` (InputError, naming ``--allow-remote``)."""
    if not text:
        return "127.0.0.1", 0
    host, sep, port_s = text.rpartition(":")
    if not sep:
        host, port_s = text, "0"
    host = host.strip("[]") or "127.0.0.1"
    try:
        port = int(port_s or "0")
    except ValueError:
        raise InputError(f"not a port: {port_s!r}", "--bind") from None
    if not 0 <= port <= 65535:
        raise InputError(f"port {port} is out of range", "--bind")
    if host == "localhost":
        host = "127.0.0.1"
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        raise InputError(f"not an IP address: {host!r} (name the address to bind)", "--bind") from None
    if not ip.is_loopback and not allow_remote:
        raise InputError(f"{host} is not a loopback address: the live view would be reachable "
                         f"from other machines; add --allow-remote to mean it", "--bind")
    return host, port


def is_loopback(host: str) -> bool:
    return ipaddress.ip_address(host).is_loopback


class Source(Protocol):
    """What the application serves: a run's channel, its door, the run list, its log."""

    reports_dir: Path

    def channel(self, run_id: int) -> Channel | None: ...
    def control(self, run_id: int, action: str) -> tuple[int, str]: ...
    def runs(self) -> list[dict] | None: ...
    def default_run(self) -> int | None: ...
    def log_path(self, run_id: int) -> Path | None: ...
    def attach(self, loop) -> None: ...


def _json(obj, status: int = 200) -> Response:
    return Response(dumps(obj), status_code=status, media_type="application/json",
                    headers=SECURITY_HEADERS)


def _page(name: str, **values: str) -> HTMLResponse:
    text = (STATIC / name).read_text(encoding="utf-8")
    for k, v in values.items():
        text = text.replace("{{" + k + "}}", html.escape(v, quote=True))
    return HTMLResponse(text, headers=SECURITY_HEADERS)


def make_app(source: Source, token: str, *, title: str = "bench live view",
             allowed_hosts: list[str] | None = None) -> Starlette:
    report_lock = threading.Lock()

    async def index(request: Request) -> Response:
        if source.runs() is None:
            rid = source.default_run()
            return _page("live.html", run="" if rid is None else str(rid), title=title, mode="scan")
        return await run_list(request)

    async def run_list(request: Request) -> Response:
        runs = await run_in_threadpool(source.runs)
        if runs is None:  # a scan's server: its one run
            return RedirectResponse("/" + (("?" + request.url.query) if request.url.query else ""))
        q = request.url.query
        suffix = ("?" + q) if q else ""
        rows = []
        for r in runs:
            v = r.get("verdict")
            verdict = "" if v is None else ("PASS" if v else "FAIL")
            start = time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(r["start"])) if r["start"] else ""
            rows.append(
                "<tr data-run='{id}'><td><a href='/run/{id}{sfx}'>{id}</a></td><td>{scene}</td>"
                "<td>{rig}</td><td>{start}</td><td class='status-{status}'>{status}</td>"
                "<td class='verdict-{vcls}'>{verdict}</td><td>{done} / {planned}</td></tr>".format(
                    id=int(r["id"]), sfx=html.escape(suffix, quote=True),
                    scene=html.escape(r["scene_path"]), rig=html.escape(r["rig"]),
                    start=html.escape(start), status=html.escape(r["status"]),
                    vcls=verdict.lower() or "none", verdict=verdict, done=int(r["done"]),
                    planned=int(r["planned"])))
        body = "\n".join(rows) or "<tr><td colspan='7'>no runs in this log yet</td></tr>"
        text = (STATIC / "runs.html").read_text(encoding="utf-8")
        text = text.replace("{{title}}", html.escape(title)).replace("{{rows}}", body)
        return HTMLResponse(text, headers=SECURITY_HEADERS)

    async def api_runs(request: Request) -> Response:
        runs = await run_in_threadpool(source.runs)
        if runs is None:
            rid = source.default_run()
            runs = [] if rid is None else [{"id": rid}]
        return _json({"runs": runs})

    async def run_page(request: Request) -> Response:
        rid = request.path_params["run"]
        if await run_in_threadpool(source.channel, rid) is None:
            return _json({"error": f"no run {rid}"}, 404)
        mode = "log" if source.default_run() is None else "scan"
        return _page("live.html", run=str(rid), title=title, mode=mode)

    async def snapshot(request: Request) -> Response:
        ch = await run_in_threadpool(source.channel, request.path_params["run"])
        if ch is None:
            return _json({"error": "no such run"}, 404)
        return Response(ch.snapshot(), media_type="application/json", headers=SECURITY_HEADERS)

    async def stream(request: Request) -> Response:
        ch = await run_in_threadpool(source.channel, request.path_params["run"])
        if ch is None:
            return _json({"error": "no such run"}, 404)
        viewer = ch.add_viewer()
        first = ch.snapshot()

        async def events():
            try:
                yield {"event": "snapshot", "data": first}
                while True:
                    item = await viewer.queue.get()
                    if item is CLOSE:
                        yield {"event": "end", "data": "{}"}
                        return
                    if item is RESYNC:  # it fell behind: the whole view, and what it lost
                        snap = json.loads(ch.snapshot())
                        snap["viewer_dropped"] = viewer.dropped
                        yield {"event": "snapshot", "data": dumps(snap)}
                        continue
                    yield {"data": item}
            finally:
                ch.remove_viewer(viewer)

        return EventSourceResponse(events(), ping=10, headers=SECURITY_HEADERS, send_timeout=10)

    async def control(request: Request) -> Response:
        rid = request.path_params["run"]
        try:
            body = await request.json()
        except (ValueError, UnicodeDecodeError):
            body = {}
        if not isinstance(body, dict):
            body = {}
        given = request.headers.get("x-bench-token") or body.get("token") or ""
        if not isinstance(given, str) or not hmac.compare_digest(given.encode(), token.encode()):
            return _json({"ok": False, "message": "control needs the live view's token"}, 403)
        action = body.get("action")
        if action not in ACTIONS:
            return _json({"ok": False, "message": f"action must be one of {', '.join(ACTIONS)}"}, 400)
        code, message = await run_in_threadpool(source.control, rid, action)
        return _json({"ok": code == 200, "message": message}, code)

    async def report_file(request: Request) -> Response:
        rid = request.path_params["run"]
        name = request.path_params["name"]
        base = (source.reports_dir / str(rid)).resolve()
        target = (base / name).resolve()
        if not target.is_relative_to(base) or target == base:
            return _json({"error": "not a report file"}, 404)
        if not (base / "index.html").is_file():
            status, message = await run_in_threadpool(_render, rid)
            if status != 200:
                return _json({"error": message}, status)
        if not target.is_file():
            return _json({"error": "no such report file"}, 404)
        return FileResponse(target, headers=SECURITY_HEADERS)

    def _render(rid: int) -> tuple[int, str]:
        from bench.report import write_report
        from bench.store.runlog import RunLog

        log = source.log_path(rid)
        if log is None:
            return 404, f"no run {rid}"
        with report_lock:
            base = source.reports_dir / str(rid)
            if (base / "index.html").is_file():
                return 200, "ok"
            with RunLog(log, readonly=True) as lg:
                try:
                    run = lg.run(rid)
                except InputError:
                    return 404, f"no run {rid}"
                if run["status"] not in FINAL_STATES:
                    return 409, f"run {rid} is still running: its report comes when it ends"
                tmp = base.with_name(f".{rid}.partial")
                write_report(lg, rid, tmp)
                tmp.replace(base)
        return 200, "ok"

    async def static(request: Request) -> Response:
        name = request.path_params["name"]
        if name == "plotly.min.js":
            return FileResponse(plotly_js(), media_type="text/javascript", headers=SECURITY_HEADERS)
        if name not in ("live.js", "live.css", "runs.css"):
            return _json({"error": "no such file"}, 404)
        media = "text/javascript" if name.endswith(".js") else "text/css"
        return Response((STATIC / name).read_bytes(), media_type=media, headers=SECURITY_HEADERS)

    @contextlib.asynccontextmanager
    async def lifespan(app):
        source.attach(asyncio.get_running_loop())
        yield

    async def favicon(request: Request) -> Response:  # a report page asks for one: none
        return Response(status_code=204, headers=SECURITY_HEADERS)

    routes = [
        Route("/", index), Route("/favicon.ico", favicon), Route("/runs", run_list), Route("/api/runs", api_runs),
        Route("/run/{run:int}", run_page),
        Route("/api/run/{run:int}/snapshot", snapshot),
        Route("/api/run/{run:int}/stream", stream),
        Route("/api/run/{run:int}/control", control, methods=["POST"]),
        Route("/reports/{run:int}/{name:path}", report_file),
        Route("/static/{name}", static),
    ]
    middleware = [Middleware(TrustedHostMiddleware, allowed_hosts=allowed_hosts)] if allowed_hosts else []
    return Starlette(routes=routes, middleware=middleware, lifespan=lifespan)


class LiveServer:
    """The application on its own thread (uvicorn), bound before it starts."""

    def __init__(self, source: Source, *, host: str = "127.0.0.1", port: int = 0,
                 token: str | None = None, title: str = "bench live view"):
        self.source = source
        self.token = token or new_token()
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            self.sock.close()
            raise InputError(f"cannot listen on {host}:{port}: {exc.strerror}", "--bind") from None
        self.host, self.port = host, self.sock.getsockname()[1]
        hosts = None
        if is_loopback(host):  # a page reached by another name (DNS rebinding) is refused
            hosts = ["127.0.0.1", "localhost", "[::1]", "::1", host]
        self.app = make_app(source, self.token, title=title, allowed_hosts=hosts)
        config = uvicorn.Config(self.app, log_level="warning", access_log=False,
                                timeout_graceful_shutdown=2, lifespan="on", ws="none")
        self.server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._serve, name="live-view server", daemon=True)
        self.error: BaseException | None = None

    @property
    def url(self) -> str:
        h = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{h}:{self.port}/"

    def line(self) -> str:
        return f"live view: {self.url}?token={self.token}"

    def _serve(self) -> None:
        try:
            self.server.run(sockets=[self.sock])
        except BaseException as exc:  # noqa: BLE001 - reported by start()/stop()
            self.error = exc

    def start(self, timeout: float = 10.0) -> "LiveServer":
        self._thread.start()
        end = time.monotonic() + timeout
        while not self.server.started and self._thread.is_alive() and time.monotonic() < end:
            time.sleep(0.01)
        if not self.server.started:
            raise RuntimeError(f"the live view did not start: {self.error!r}")
        return self

    def announce(self, stream=None) -> None:
        stream = stream or sys.stderr
        if not is_loopback(self.host):
            stream.write(f"warning: the live view listens on {self.host}:{self.port}, reachable "
                         f"from other machines: it shows the run's scene, frames and events, and "
                         f"the token in the URL below pauses and stops the run\n")
        stream.write(self.line() + "\n")
        stream.flush()

    def stop(self, timeout: float = 5.0) -> None:
        self.server.should_exit = True
        self._thread.join(timeout)
        with contextlib.suppress(OSError):
            self.sock.close()
