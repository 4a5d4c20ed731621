"""Fixtures of the live view's tests: served scans and logs in their own processes, and a
headless Chromium (Debian's ``chromium`` package) driven by Playwright through
``executable_path``; Playwright's own browser download is never used.

Outside CI (``CI`` unset) the browser tests skip, saying why, when no Chromium is installed; in
CI they fail instead (``.ci/run`` installs it)."""
from __future__ import annotations

import os
import queue
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_RIG = ROOT / "bench" / "scene" / "default_rig.toml"
FULL_DISK = ROOT / "scenes" / "full_disk.toml"
CHROMIUM = os.environ.get("BENCH_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync"]


def real_rig(folder: Path) -> Path:
    """The default simulated rig on the wall clock (``clock = "real"``, named ``sim-real``), written
    into ``folder``: the simulated plant in real time, so that a full disk takes tens of seconds
    and a browser can pause and stop it. Made from the one default rig, not a copy of it."""
    text = DEFAULT_RIG.read_text()
    assert '\nname = "sim"' in text and '\nclock = "sim"' in text
    p = folder / "sim-real.toml"
    p.write_text(text.replace('\nname = "sim"', '\nname = "sim-real"', 1)
                 .replace('\nclock = "sim"', '\nclock = "real"', 1))
    return p


def long_full_disk(folder: Path) -> Path:
    """The full-disk scene, three passes (about a minute on the wall-clock rig): a browser test
    stops it long before it could end on its own, however busy the machine."""
    text = FULL_DISK.read_text()
    assert "repeats = 1" in text
    p = folder / "full_disk_x3.toml"
    p.write_text(text.replace("repeats = 1", "repeats = 3", 1))
    return p


class Served:
    """A ``bench`` command in its own process that serves: its URL and token, its stderr."""

    def __init__(self, args: list[str], cwd: Path, timeout: float = 60.0):
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen([sys.executable, "-m", "bench.cli", *args], cwd=cwd,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     env=env)
        self.lines: queue.Queue = queue.Queue()
        self.stderr: list[str] = []
        self.stdout = ""
        self._out: list[str] = []
        self._readers = [threading.Thread(target=self._read, daemon=True),
                         threading.Thread(target=self._read_out, daemon=True)]
        for t in self._readers:
            t.start()
        self.url = self.token = None
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            if line.startswith("live view: "):
                full = line.split(": ", 1)[1].strip()
                self.url, _, self.token = full.partition("?token=")
                break
        if self.url is None:
            self.kill()
            raise AssertionError(f"no 'live view:' line from bench {' '.join(args)}: {self.stderr}")

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.stderr.append(line)
            self.lines.put(line)

    def _read_out(self) -> None:
        for line in self.proc.stdout:
            self._out.append(line)

    def page_url(self, path: str = "", token: bool = True) -> str:
        return self.url + path.lstrip("/") + (f"?token={self.token}" if token else "")

    def wait(self, timeout: float = 90.0) -> int:
        self.proc.wait(timeout=timeout)
        for t in self._readers:  # every line of both streams read (by these threads only)
            t.join(10)
        self.stdout = "".join(self._out)
        return self.proc.returncode

    def interrupt(self, timeout: float = 30.0) -> int:
        self.proc.send_signal(signal.SIGINT)
        return self.wait(timeout)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        for t in self._readers:
            t.join(10)
        for f in (self.proc.stdout, self.proc.stderr):
            f.close()


@pytest.fixture
def serve(tmp_path):
    started: list[Served] = []

    def start(*args: str, cwd: Path | None = None) -> Served:
        s = Served(list(args), cwd or ROOT)
        started.append(s)
        return s

    yield start
    for s in started:
        s.kill()


def frames_logged(db: Path, run_id: int = 1) -> int:
    """Frames of the run in the log (0 while the log is still being made)."""
    if not Path(db).is_file():
        return 0
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return con.execute("SELECT COUNT(*) FROM frames WHERE run_id = ?", (run_id,)).fetchone()[0]
    except sqlite3.OperationalError:  # no table yet (the scan is creating the log)
        return 0
    finally:
        con.close()


def wait_for(pred, timeout: float = 30.0, step: float = 0.1, what: str = "a condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        got = pred()
        if got:
            return got
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


# -- the browser ------------------------------------------------------------------------------
def _no_browser_reason() -> str | None:
    if not (Path(CHROMIUM).is_file() and os.access(CHROMIUM, os.X_OK)):
        return f"no Chromium at {CHROMIUM} (apt-get install chromium; .ci/run does)"
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the playwright package is not installed (pip install -c constraints.txt -e '.[test]')"
    return None


@pytest.fixture
def chromium(tmp_path):
    why = _no_browser_reason()
    if why is not None:
        if os.environ.get("CI"):
            pytest.fail(f"browser tests must run in CI: {why}")
        pytest.skip(f"browser tests skipped: {why}")
    from playwright.sync_api import sync_playwright

    profile = tmp_path / "chromium-profile"  # a fresh --user-data-dir per test
    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            str(profile), executable_path=CHROMIUM, headless=True, args=CHROMIUM_FLAGS,
            viewport={"width": 1250, "height": 1000})
        yield ctx
        ctx.close()


class Page:
    """A browser tab that records console errors and page errors."""

    def __init__(self, ctx, shots: Path):
        self.page = ctx.new_page()
        self.errors: list[str] = []
        self.shots = shots
        self.page.on("console", lambda m: self.errors.append(m.text) if m.type == "error" else None)
        self.page.on("pageerror", lambda e: self.errors.append(f"page error: {e}"))
        self.page.on("dialog", lambda d: d.accept())  # Stop's confirmation: yes

    def shot(self, name: str) -> Path:
        path = self.shots / f"{name}.png"
        self.page.screenshot(path=str(path), full_page=True)
        assert path.stat().st_size > 10_000, f"screenshot {path} is nearly empty"
        return path


@pytest.fixture
def browser_page(chromium, tmp_path):
    shots = tmp_path / "screenshots"  # the test's artefacts, under pytest's tmp dir
    shots.mkdir()
    pages: list[Page] = []

    def new() -> Page:
        p = Page(chromium, shots)
        pages.append(p)
        return p

    yield new
    for p in pages:
        p.page.close()

