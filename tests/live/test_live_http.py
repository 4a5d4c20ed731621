"""The live view's commands and HTTP interface, without a browser: what ``bench scan --serve``
prints and returns, ``--linger``, the bind rule, and ``bench serve``'s safety (token, GET never
changes state, reports only from the reports folder, scene text escaped, only local URLs, the
Host check). Every server here is another process on 127.0.0.1."""
from __future__ import annotations

import http.client
import json
import re
import shutil
import signal
import subprocess
import sys
import time
import urllib.parse
from html.parser import HTMLParser
from pathlib import Path

import pytest

from tests.live.conftest import ROOT, wait_for

POINT = ROOT / "scenes" / "point.toml"
LINE = re.compile(r"^live view: http://127\.0\.0\.1:(\d+)/\?token=([A-Za-z0-9_\-]{20,})$")


def _get(url: str, path: str, *, headers=None, method="GET", body=None):
    u = urllib.parse.urlsplit(url)
    c = http.client.HTTPConnection(u.hostname, u.port, timeout=10)
    try:
        c.request(method, path, body=body, headers=headers or {})
        r = c.getresponse()
        return r.status, dict(r.getheaders()), r.read()
    finally:
        c.close()


def _post(url, run, body, token=None):
    h = {"Content-Type": "application/json", **({"X-Bench-Token": token} if token else {})}
    status, _, data = _get(url, f"/api/run/{run}/control", method="POST",
                           body=json.dumps(body).encode(), headers=h)
    return status, json.loads(data)


def _bench(*args, cwd=ROOT, timeout=60):
    return subprocess.run([sys.executable, "-m", "bench.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout)


def test_scan_serve_prints_one_line_and_exits_with_the_runs_code(serve, tmp_path):
    s = serve("scan", str(POINT), "--out", str(tmp_path / "runs"), "--serve")
    assert s.wait() == 0
    lines = [ln.rstrip("\n") for ln in s.stderr if ln.startswith("live view")]
    assert len(lines) == 1 and LINE.match(lines[0]), s.stderr
    assert "run 1 completed" in s.stdout and "PASS" in s.stdout


def test_scan_serve_linger_serves_the_final_state_until_ctrl_c(serve, tmp_path):
    s = serve("scan", str(POINT), "--out", str(tmp_path / "runs"), "--serve", "--linger")
    wait_for(lambda: any("still serving" in ln for ln in s.stderr), 60, what="the linger line")
    status, _, body = _get(s.url, "/api/run/1/snapshot")
    snap = json.loads(body)
    assert status == 200 and snap["state"] == "finished"
    assert snap["finished"]["status"] == "completed" and snap["finished"]["verdict"]["passed"]
    assert len(snap["frames"]) == snap["run"]["planned"]
    # the report renders on demand into <out>/reports/1/
    status, _, body = _get(s.url, "/reports/1/summary.json")
    assert status == 200 and json.loads(body)["verdict"]["passed"] is True
    assert (tmp_path / "runs" / "reports" / "1" / "index.html").is_file()
    assert s.interrupt() == 0  # the run's code, after Ctrl-C


def test_the_page_cannot_release_a_pause_file_but_can_stop_the_run(serve, tmp_path):
    """The doors combine as the engine's control says: the PAUSE file (``--paused`` makes it)
    holds the run whatever the page asks; a stop from the page wins."""
    out = tmp_path / "runs"
    s = serve("scan", str(POINT), "--out", str(out), "--serve", "--paused")
    wait_for(lambda: json.loads(_get(s.url, "/api/run/0/snapshot")[2])["state"] == "paused", 30,
             what="the run paused by its PAUSE file")
    status, body = _post(s.url, 0, {"action": "resume"}, s.token)
    assert status == 409 and "PAUSE" in body["message"] and "removed" in body["message"]
    assert (out / "PAUSE").exists()
    assert _post(s.url, 1, {"action": "stop"}, s.token)[0] == 200
    assert s.wait() == 130
    snap_reason = [ln for ln in s.stderr if "aborted" in ln]
    assert snap_reason and "stopped from the live view" in snap_reason[-1]


@pytest.mark.parametrize("args, message", [
    (["--serve", "--bind", "0.0.0.0:0"], "--allow-remote"),
    (["--serve", "--bind", "10.1.2.3:8000"], "--allow-remote"),
    (["--linger"], "--linger needs --serve"),
    (["--bind", "127.0.0.1:0"], "--bind needs --serve"),
])
def test_scan_serve_refuses_before_anything_moves(tmp_path, args, message):
    r = _bench("scan", str(POINT), "--out", str(tmp_path / "runs"), *args)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert not (tmp_path / "runs" / "runlog.sqlite").exists()


def test_bench_serve_needs_a_log_and_stops_on_sigterm(serve, tmp_path):
    r = _bench("serve", "--log", str(tmp_path / "none.sqlite"))
    assert r.returncode == 2 and "no such run log" in r.stderr
    assert _bench("scan", str(POINT), "--out", str(tmp_path)).returncode == 0
    s = serve("serve", "--log", str(tmp_path / "runlog.sqlite"))
    assert LINE.match(f"live view: {s.url}?token={s.token}")
    s.proc.send_signal(signal.SIGTERM)
    assert s.wait(20) == 0


class _Refs(HTMLParser):
    def __init__(self):
        super().__init__()
        self.refs: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.refs += [v for k, v in attrs if k in ("src", "href", "action") and v is not None]


@pytest.fixture(scope="module")
def markup_log(tmp_path_factory):
    """A runs folder with a finished run of a scene whose name and description are markup
    (one `bench scan` for the module; each test serves its own copy of the folder)."""
    tmp = tmp_path_factory.mktemp("markup")
    scene = tmp / "<img src=x onerror=alert(3)>.toml"  # markup in the path, too
    text = POINT.read_text().replace('name = "point"', 'name = "<script>alert(1)</script>"', 1)
    text = re.sub(r'^description = .*$', 'description = "<img src=x onerror=alert(2)>"', text,
                  count=1, flags=re.M)
    scene.write_text(text + '\n[output]\nstem = "evil"\n')
    out = tmp / "runs"
    r = _bench("scan", str(scene), "--out", str(out))
    assert r.returncode in (0, 1), r.stderr
    return out


@pytest.fixture
def log_served(serve, tmp_path, markup_log):
    """That log, copied into this test's folder (nothing a test does reaches another's), served."""
    out = tmp_path / "runs"
    shutil.copytree(markup_log, out)
    (tmp_path / "secret.txt").write_text("not for the browser")
    return serve("serve", "--log", str(out / "runlog.sqlite")), out


def test_control_needs_the_token_and_a_post(log_served):
    s, out = log_served
    assert _post(s.url, 1, {"action": "stop"})[0] == 403
    assert _post(s.url, 1, {"action": "stop", "token": "x" * 24})[0] == 403
    assert _post(s.url, 1, {"action": "explode"}, s.token)[0] == 400
    status, body = _post(s.url, 1, {"action": "stop"}, s.token)
    assert status == 409 and "not running" in body["message"]  # a finished run: nothing to stop
    status, _, _ = _get(s.url, f"/api/run/1/control?action=stop&token={s.token}")
    assert status == 405  # GET never changes state
    assert not (out / "STOP").exists() and not (out / "PAUSE").exists()


def test_report_files_come_only_from_the_reports_folder(log_served, tmp_path):
    s, out = log_served
    status, headers, body = _get(s.url, "/reports/1/index.html")
    assert status == 200 and b"<html" in body.lower()
    assert (out / "reports" / "1" / "frames.csv").is_file()
    (out / "reports" / "1" / "link.txt").symlink_to(tmp_path / "secret.txt")
    for path in ("/reports/1/../../runlog.sqlite", "/reports/1/%2e%2e/%2e%2e/runlog.sqlite",
                 "/reports/1/..%2f..%2frunlog.sqlite", "/reports/1/%2e%2e%2f%2e%2e%2f..%2fsecret.txt",
                 "/reports/1/link.txt", "/reports/1//etc/passwd", "/reports/1/",
                 "/reports/2/index.html", "/static/../runlog.sqlite", "/static/conftest.py"):
        status, _, body = _get(s.url, path)
        assert status == 404, (path, status)
        assert b"not for the browser" not in body and b"SQLite format" not in body


def test_scene_text_is_escaped_and_pages_load_nothing_from_outside(log_served):
    s, _ = log_served
    status, headers, body = _get(s.url, "/")
    page = body.decode()
    assert status == 200 and "<img src=x" not in page
    assert "&lt;img src=x onerror=alert(3)&gt;.toml" in page  # the scene's path, escaped
    assert headers["content-security-policy"].startswith("default-src 'self'")
    for path in ("/", "/run/1"):
        refs = _Refs()
        refs.feed(_get(s.url, path)[2].decode())
        assert refs.refs and all(r.startswith(("/", "data:")) and not r.startswith("//")
                                 for r in refs.refs), refs.refs
        for ref in refs.refs:
            if ref.startswith("/static/"):
                assert _get(s.url, ref)[0] == 200, ref
    js = _get(s.url, "/static/live.js")[2].decode()
    assert not re.search(r"https?://", js) and "innerHTML" not in js
    # the snapshot carries the scene's text as data (the page sets it as text, never HTML)
    snap = json.loads(_get(s.url, "/api/run/1/snapshot")[2])
    assert snap["plan"]["scene_name"] == "<script>alert(1)</script>"


def test_a_page_asked_for_by_another_host_name_is_refused(log_served):
    s, _ = log_served
    assert _get(s.url, "/", headers={"Host": "attacker.example"})[0] == 400
    assert _get(s.url, "/", headers={"Host": f"localhost:{urllib.parse.urlsplit(s.url).port}"})[0] == 200


def test_the_stream_starts_with_the_whole_view(log_served):
    s, _ = log_served
    u = urllib.parse.urlsplit(s.url)
    c = http.client.HTTPConnection(u.hostname, u.port, timeout=10)
    c.request("GET", "/api/run/1/stream")
    r = c.getresponse()
    assert r.status == 200 and r.getheader("content-type").startswith("text/event-stream")
    got = b""
    end = time.monotonic() + 10
    while b"\r\n\r\n" not in got and b"\n\n" not in got and time.monotonic() < end:
        got += r.read1(65536)
    c.close()
    text = got.decode()
    assert text.startswith("event: snapshot")
    data = json.loads(text.split("data: ", 1)[1].split("\r\n", 1)[0].split("\n", 1)[0])
    assert data["run"]["id"] == 1 and data["state"] == "finished"


def test_a_run_whose_process_died_is_shown_stale_and_not_controlled(serve, tmp_path):
    from tests.live.conftest import FULL_DISK, frames_logged, real_rig

    out = tmp_path / "runs"
    db = out / "runlog.sqlite"
    scan = subprocess.Popen([sys.executable, "-m", "bench.cli", "scan", str(FULL_DISK), "--rig",
                             str(real_rig(tmp_path)), "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_for(lambda: db.exists() and frames_logged(db) >= 1, 30, what="a frame logged")
    finally:
        scan.kill()  # SIGKILL: the log still says running
        scan.wait(10)
    s = serve("serve", "--log", str(db))
    runs = json.loads(_get(s.url, "/api/runs")[2])["runs"]
    assert runs[0]["status"] == "running (no live process)"
    snap = json.loads(_get(s.url, "/api/run/1/snapshot")[2])
    assert snap["state"].startswith("stale") and "--resume" in snap["state"]
    status, body = _post(s.url, 1, {"action": "stop"}, s.token)
    assert status == 409 and not (out / "STOP").exists()


def test_sigterm_stops_a_served_scan_pushes_the_end_and_closes_the_server(serve, tmp_path):
    from tests.live.conftest import long_full_disk, real_rig

    out = tmp_path / "runs"
    s = serve("scan", str(long_full_disk(tmp_path)), "--rig", str(real_rig(tmp_path)), "--out", str(out),
              "--serve")
    wait_for(lambda: len(json.loads(_get(s.url, "/api/run/0/snapshot")[2])["frames"]) >= 1, 30,
             what="a frame")
    s.proc.send_signal(signal.SIGTERM)
    assert s.wait(30) == 130
    assert "run 1 aborted" in s.stdout
    with pytest.raises(OSError):  # nothing listens any more
        _get(s.url, "/api/runs")


def test_bench_serve_listens_on_loopback_only(log_served):
    """Inspected from outside through /proc, as the simulated rig's servers are."""
    from tests.reliability.test_security import _assert_loopback_only, _listening, inet_sockets

    s, _ = log_served
    socks = inet_sockets(s.proc.pid)
    _assert_loopback_only(socks)
    listening = _listening(socks, {x["inode"] for x in socks})
    assert [x["lport"] for x in listening] == [int(urllib.parse.urlsplit(s.url).port)]
