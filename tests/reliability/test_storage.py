"""The run log on damaged or read-only storage. A log with a page overwritten (each page in
turn) is refused by ``bench report`` and ``bench scan --resume`` (exit 2, how to recover), or,
where the page was not in use, reported exactly as the intact log: a damaged page never yields
a verdict. A log on a read-only filesystem (a read-only bind mount in a private mount
namespace) is still reported, and a report never writes to the log it reads."""
from __future__ import annotations

import contextlib
import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bench.cli import main

ROOT = Path(__file__).resolve().parents[2]
POINT = ROOT / "scenes" / "point.toml"
PAGE = 4096


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def intact(tmp_path_factory):
    """A completed 20-frame run and a copy stopped after 10 frames (for --resume), each in a
    log folded into its main file (no WAL), and the intact log's report summary."""
    d = tmp_path_factory.mktemp("intact")
    assert _run(["scan", str(POINT), "--out", str(d / "runs")])[0] == 0
    code, out, err = _run(["report", "1", "--log", str(d / "runs" / "runlog.sqlite"),
                           "--out", str(d / "rep"), "--plots", "none"])
    assert code == 0, err
    summary = json.loads((d / "rep" / "summary.json").read_text())
    return d / "runs" / "runlog.sqlite", summary


def _pages(path: Path) -> int:
    return path.stat().st_size // PAGE


@pytest.mark.slow
def test_each_overwritten_page_is_refused_or_harmless(intact, tmp_path):
    log, want = intact
    assert not Path(str(log) + "-wal").exists() or Path(str(log) + "-wal").stat().st_size == 0
    n = _pages(log)
    assert n >= 8
    refused = 0
    for page in range(n):
        d = tmp_path / f"p{page}"
        d.mkdir()
        bad = d / "runlog.sqlite"
        data = bytearray(log.read_bytes())
        data[page * PAGE:(page + 1) * PAGE] = bytes((i * 131 + page) % 251 for i in range(PAGE))
        bad.write_bytes(bytes(data))
        code, out, err = _run(["report", "1", "--log", str(bad), "--out", str(d / "rep"),
                               "--plots", "none"])
        if code == 0:  # the page held nothing the run's report reads: the same report
            got = json.loads((d / "rep" / "summary.json").read_text())
            assert got["summary"] == want["summary"] and got["verdict"] == want["verdict"], page
            continue
        refused += 1
        assert code == 2, (page, err)
        line, = err.splitlines()
        assert "damaged" in line or "not a run log" in line, (page, line)
        assert "PASS" not in out and not (d / "rep" / "summary.json").exists()
        if "damaged" in line:
            assert ".recover" in line
    assert refused >= n // 2  # most pages are in use: the check is doing the work


def test_a_damaged_log_cannot_be_resumed(intact, tmp_path):
    log, _ = intact
    out = tmp_path / "runs"
    out.mkdir()
    data = bytearray(log.read_bytes())
    data[2 * PAGE:3 * PAGE] = b"\xa5" * PAGE
    (out / "runlog.sqlite").write_bytes(bytes(data))
    code, so, err = _run(["scan", str(POINT), "--out", str(out), "--resume", "1"])
    assert code == 2 and "damaged" in err and "completed" not in so, err


def test_a_report_never_writes_to_the_log(intact, tmp_path):
    log, want = intact
    d = tmp_path / "logdir"
    d.mkdir()
    copy = d / "runlog.sqlite"
    shutil.copy(log, copy)
    before = copy.read_bytes()
    code, out, err = _run(["report", "1", "--log", str(copy), "--out", str(tmp_path / "rep"),
                           "--plots", "none"])
    assert code == 0, err
    assert copy.read_bytes() == before
    assert json.loads((tmp_path / "rep" / "summary.json").read_text())["summary"] == want["summary"]


def test_a_log_on_read_only_storage_is_reported(intact, tmp_path):
    log, want = intact
    src, mnt = tmp_path / "src", tmp_path / "ro"
    src.mkdir()
    mnt.mkdir()
    shutil.copy(log, src / "runlog.sqlite")
    rep = tmp_path / "rep"
    script = (f"mount --bind {src} {mnt} && mount -o remount,bind,ro {mnt} && "
              f"! touch {mnt}/probe 2>/dev/null && "
              f"exec {sys.executable} -m bench.cli report 1 --log {mnt}/runlog.sqlite "
              f"--out {rep} --plots none")
    probe = subprocess.run(["unshare", "-m", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip(f"no private mount namespace here: {probe.stderr.decode().strip()}")
    p = subprocess.run(["unshare", "-m", "sh", "-c", script], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "run 1 (completed): PASS" in p.stdout
    assert json.loads((rep / "summary.json").read_text())["summary"] == want["summary"]
