"""The live view in a real browser (headless Chromium): a simulated full-disk scan on the wall
clock (the default rig with clock = "real", tests/live/conftest.py real_rig; three passes: about a minute, stopped from the page long
before), watched, paused, resumed and stopped from the
page; a log served by ``bench serve`` with a finished run and one in progress in another
process. Screenshots are kept under the test's tmp dir (``screenshots/``)."""
from __future__ import annotations

import json
import sqlite3
import time
import urllib.request

import pytest

from tests.live.conftest import ROOT, frames_logged, long_full_disk, real_rig, wait_for

pytestmark = pytest.mark.slow


def _frames_shown(page) -> int:
    return int(page.text_content("#done") or "0")


def _drawn(page) -> None:
    """Both plots are drawn: SVG with points in them."""
    for plot in ("#map", "#errplot"):
        n = page.eval_on_selector_all(f"{plot} svg .scatterlayer .point", "els => els.length")
        assert n > 0, f"{plot}: nothing drawn"


def _events(db, kind):
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return [r[0] for r in con.execute(
            "SELECT wall_time FROM events WHERE run_id = 1 AND kind = ? ORDER BY rowid", (kind,))]
    finally:
        con.close()


def _frames_between(db, t0, t1) -> int:
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return con.execute("SELECT COUNT(*) FROM frames WHERE run_id = 1 AND wall_time > ? "
                           "AND wall_time < ?", (t0, t1)).fetchone()[0]
    finally:
        con.close()


def _post(url, body, token=None):
    req = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                 headers={"Content-Type": "application/json",
                                          **({"X-Bench-Token": token} if token else {})})
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status
    except urllib.error.HTTPError as exc:
        return exc.code


def test_a_served_scan_is_watched_paused_resumed_and_stopped_from_the_page(serve, browser_page, tmp_path):
    out = tmp_path / "runs"
    db = out / "runlog.sqlite"
    s = serve("scan", str(long_full_disk(tmp_path)), "--rig", str(real_rig(tmp_path)), "--out", str(out),
              "--serve")
    assert s.url.startswith("http://127.0.0.1:")

    p = browser_page()
    page = p.page
    page.goto(s.page_url())
    # frames appear, pushed
    wait_for(lambda: _frames_shown(page) >= 3, 30, what="frames on the page")
    assert page.text_content("#state") in ("running", "homing")
    page.wait_for_timeout(400)  # one redraw (4 a second)
    _drawn(p.page)
    # pushed within 1 s of the frame's commit (the page's clock against the frame's wall time):
    # nine frames in ten at least, whatever the load; the slowest one is shown on the page (a
    # machine overloaded by other jobs has delayed one by 1.6 s)
    lag = float(page.get_attribute("#conn", "data-p90-lag"))
    print(f"pushed frames' lag: 90 % within {lag:.3f} s, max {page.get_attribute('#conn', 'data-max-lag')} s")
    assert 0 < lag < 1.0, lag
    p.shot("1-running")

    # a page without the token: read-only, and its control requests are refused
    ro = browser_page()
    ro.page.goto(s.page_url(token=False))
    wait_for(lambda: _frames_shown(ro.page) > 0, 20, what="frames on the read-only page")
    assert not ro.page.is_visible("#pause") and ro.page.is_visible("#readonly")
    status = ro.page.evaluate("""async () => (await fetch('/api/run/1/control', {method: 'POST',
        headers: {'Content-Type': 'application/json'}, body: JSON.stringify({action: 'stop'})})).status""")
    assert status == 403
    assert _post(s.url + "api/run/1/control", {"action": "pause", "token": "wrong"}) == 403
    ro.shot("2-read-only")

    # reload mid-run: the whole state so far comes back
    before = _frames_shown(page)
    page.reload()
    wait_for(lambda: _frames_shown(page) >= before, 10, what="the frames again after the reload")
    assert page.text_content("#title") == "run 1"

    # pause: the run holds after the frame in flight, and logs no frame while paused
    page.click("#pause")
    wait_for(lambda: page.text_content("#state") == "paused", 10, what="the paused state")
    held = frames_logged(db)
    time.sleep(1.5)
    assert frames_logged(db) == held
    assert page.text_content("#left") == "paused"
    p.shot("3-paused")
    page.click("#resume")
    wait_for(lambda: page.text_content("#state") == "running", 10, what="running again")
    wait_for(lambda: frames_logged(db) > held, 10, what="frames after the resume")
    (paused_at,), (resumed_at,) = _events(db, "pause"), _events(db, "resume")
    assert _frames_between(db, paused_at, resumed_at) == 0

    # stop (the confirmation is accepted): the run ends aborted, with the reason
    page.click("#stop")
    wait_for(lambda: page.is_visible("#verdict"), 20, what="the verdict")
    assert page.text_content("#state") == "finished"
    line = page.text_content("#verdict-line")
    assert "aborted" in line and "stopped from the live view" in line and "FAIL" in line
    links = page.eval_on_selector_all("#reports a", "els => els.map(a => a.getAttribute('href'))")
    assert links == ["/reports/1/index.html", "/reports/1/summary.json", "/reports/1/frames.csv"]
    p.shot("4-stopped")
    assert s.wait() == 130, s.stderr  # the run's exit code: stopped
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    status, reason = con.execute("SELECT status, reason FROM runs WHERE id = 1").fetchone()
    con.close()
    assert (status, reason) == ("aborted", "stopped from the live view")
    assert p.errors == []
    # the read-only page's one error is the refused request it was made to send
    assert ro.errors == ["Failed to load resource: the server responded with a status of 403 (Forbidden)"]


def test_bench_serve_lists_runs_shows_a_finished_one_and_controls_another_process(
        serve, browser_page, tmp_path):
    out = tmp_path / "runs"
    db = out / "runlog.sqlite"
    # a finished run (simulated clock: a second or two), then one in progress on the wall clock
    first = serve("scan", str(ROOT / "scenes" / "point.toml"), "--out", str(out), "--serve")
    assert first.wait() == 0
    s = serve("serve", "--log", str(db))
    live = serve("scan", str(long_full_disk(tmp_path)), "--rig", str(real_rig(tmp_path)), "--out", str(out),
                 "--serve")
    wait_for(lambda: frames_logged(db, 2) >= 2, 30, what="the second run's frames")

    p = browser_page()
    page = p.page
    page.goto(s.page_url())
    rows = page.eval_on_selector_all("#runs tbody tr", "els => els.map(e => e.innerText)")
    assert len(rows) == 2 and "running" in rows[0] and "completed" in rows[1] and "PASS" in rows[1]
    assert "scenes/point.toml" in rows[1] and "sim-real" in rows[0]
    p.shot("1-run-list")

    # the finished run: its verdict, and its report rendered on demand into <out>/reports/1/
    page.click("#runs tr[data-run='1'] a")
    wait_for(lambda: page.is_visible("#verdict"), 20, what="the finished run's verdict")
    assert "PASS" in page.text_content("#verdict-line")
    _drawn(page)
    p.shot("2-finished-run")
    page.click("#reports a[href='/reports/1/index.html']")
    page.wait_for_load_state()
    assert "Run 1" in page.content() or "run 1" in page.content().lower()
    assert (out / "reports" / "1" / "index.html").is_file()
    p.shot("3-report")

    # the run in progress in the other process: paused and stopped through its folder's files
    page.goto(s.page_url("run/2"))
    wait_for(lambda: _frames_shown(page) >= 2, 20, what="the live run's frames")
    page.click("#pause")
    wait_for(lambda: (out / "PAUSE").exists(), 5, what="the PAUSE file")
    wait_for(lambda: page.text_content("#state") == "paused", 10, what="paused, from the log")
    held = frames_logged(db, 2)
    time.sleep(1.0)
    assert frames_logged(db, 2) == held
    page.click("#resume")
    wait_for(lambda: not (out / "PAUSE").exists(), 5, what="the PAUSE file removed")
    wait_for(lambda: frames_logged(db, 2) > held, 10, what="frames after the resume")
    page.click("#stop")
    assert live.wait() == 130
    wait_for(lambda: page.is_visible("#verdict"), 20, what="the stopped run's verdict")
    assert "aborted" in page.text_content("#verdict-line")
    assert "STOP file" in page.text_content("#verdict-line")
    wait_for(lambda: not (out / "STOP").exists(), 5, what="the STOP file removed once the run ended")
    p.shot("4-stopped-from-another-process")
    assert p.errors == []
    assert s.interrupt() == 0
