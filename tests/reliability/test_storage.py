"""The run log on damaged or read-only storage. A log with a page overwritten (each page in
turn) is refused by ``bench report`` and ``bench scan --resume`` (exit 2, how to recover), or,
where the page was not in use, reported exactly as the intact log: a damaged page never yields
a verdict. A log on a read-only filesystem (a read-only bind mount in a private mount
namespace) is still reported, and a report never writes to the log it reads.

Storage faults mid-run: a real `bench scan` process whose files may not grow past
RLIMIT_FSIZE (the disk full for the log, without injection) exits 4 with one line naming the
log, stops the axes and marks the run aborted; `--resume` without the limit completes it,
every frame once, the frames logged before the fault unchanged. A scan into a log on read-only
storage exits 4 before anything moves."""
from __future__ import annotations

import contextlib
import json
import resource
import shutil
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from bench.cli import main
from bench.store.runlog import PAGE_SIZE
from reliability_harness import run_cli

ROOT = Path(__file__).resolve().parents[2]
POINT = ROOT / "scenes" / "point.toml"
BOX = ROOT / "tests" / "reliability" / "scenes" / "crash_box.toml"  # 36 frames, settle samples
PAGE = PAGE_SIZE  # a new log's page size (checked below, in the file's header)


@pytest.fixture(scope="module")
def intact(tmp_path_factory):
    """A completed 20-frame run and a copy stopped after 10 frames (for --resume), each in a
    log folded into its main file (no WAL), and the intact log's report summary."""
    d = tmp_path_factory.mktemp("intact")
    assert run_cli(["scan", str(POINT), "--out", str(d / "runs")])[0] == 0
    code, out, err = run_cli(["report", "1", "--log", str(d / "runs" / "runlog.sqlite"),
                           "--out", str(d / "rep"), "--plots", "none"])
    assert code == 0, err
    summary = json.loads((d / "rep" / "summary.json").read_text())
    return d / "runs" / "runlog.sqlite", summary


def _pages(path: Path) -> int:
    head = path.read_bytes()[:100]
    assert head[:16] == b"SQLite format 3\x00" and int.from_bytes(head[16:18], "big") == PAGE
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
        code, out, err = run_cli(["report", "1", "--log", str(bad), "--out", str(d / "rep"),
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
    code, so, err = run_cli(["scan", str(POINT), "--out", str(out), "--resume", "1"])
    assert code == 2 and "damaged" in err and "completed" not in so, err


def test_a_report_never_writes_to_the_log(intact, tmp_path):
    log, want = intact
    d = tmp_path / "logdir"
    d.mkdir()
    copy = d / "runlog.sqlite"
    shutil.copy(log, copy)
    before = copy.read_bytes()
    code, out, err = run_cli(["report", "1", "--log", str(copy), "--out", str(tmp_path / "rep"),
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


def _ro(db: Path):
    return sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5.0)


def _rows(db: Path, run_id: int) -> list[tuple]:
    """Every frame row of a run, in logged order (what must never change once committed)."""
    with contextlib.closing(_ro(db)) as c:
        return c.execute("SELECT * FROM frames WHERE run_id = ? ORDER BY rowid", (run_id,)).fetchall()


def _run_row(db: Path, run_id: int) -> tuple[str, str | None]:
    with contextlib.closing(_ro(db)) as c:
        return c.execute("SELECT status, reason FROM runs WHERE id = ?", (run_id,)).fetchone()


def _limited_scan(out: Path, limit: int, *, python: list[str] | None = None):
    """``bench scan BOX --out OUT`` in a process whose files may not grow past ``limit`` bytes
    (RLIMIT_FSIZE: what a full disk is to the log, without injecting anything)."""
    def limit_file_size():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    cmd = (python or [sys.executable, "-m", "bench.cli"]) + ["scan", str(BOX), "--out", str(out)]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=180,
                          preexec_fn=limit_file_size)


def _check_storage_fault_exit(p, db: Path) -> str:
    """Exit 4, no traceback, exactly one line saying storage fault and naming the log; returns it."""
    assert p.returncode == 4, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr and "Traceback" not in p.stdout, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if "storage fault" in ln]
    assert len(lines) == 1, p.stderr
    assert f"storage fault: {db}: " in lines[0], lines[0]
    return lines[0]


def test_a_full_disk_mid_run_exits_4_and_resume_completes_the_run(tmp_path):
    out = tmp_path / "runs"
    db = out / "runlog.sqlite"
    code, so, err = run_cli(["scan", str(BOX), "--out", str(out)])   # run 1: the log holds a run
    assert code == 0, err
    run1 = _rows(db, 1)
    assert len(run1) == 36
    # the WAL may grow to the log's size and some 60 kB more: a few of run 2's frames fit
    limit = db.stat().st_size + 60_000
    p = _limited_scan(out, limit)
    line = _check_storage_fault_exit(p, db)
    assert "(logging frame " in line and f"ulimit -f: {limit} bytes" in line, line
    assert p.stdout.splitlines()[0].startswith("run 2: crash_box, 36 frames")
    assert p.stdout.splitlines()[-1].startswith("run 2 aborted: ")
    before = _rows(db, 2)
    assert 0 < len(before) < 36  # the frames committed before the fault are kept
    status, reason = _run_row(db, 2)
    if status == "aborted":  # the small write marking it still fitted (it does, here)
        assert line == f"run 2 aborted: {reason}"
        assert reason.startswith(f"storage fault: {db}: ") and "\n" not in reason
        with contextlib.closing(_ro(db)) as c:
            kinds = [k for (k,) in c.execute("SELECT kind FROM events WHERE run_id = 2")]
        assert kinds[-1] == "abort"
    else:  # the honest outcome when even that did not fit: said so, and resumable
        assert status == "running" and reason is None
        assert "could not be marked aborted either" in line and "--resume 2" in line, line
    assert _rows(db, 1) == run1
    # space is back: --resume finishes the run, every frame once, nothing logged before changed
    code, so, err = run_cli(["scan", str(BOX), "--out", str(out), "--resume", "2"])
    assert code == 0, err
    assert _run_row(db, 2) == ("completed", None)
    after = _rows(db, 2)
    assert after[:len(before)] == before and len(after) == 36
    keys = lambda rows: [(r[1], r[2]) for r in rows]  # noqa: E731 - (repeat, idx)
    assert len(set(keys(after))) == 36 and set(keys(after)) == set(keys(run1))
    assert _rows(db, 1) == run1
    with contextlib.closing(_ro(db)) as c:
        assert c.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_a_file_size_limit_is_a_storage_fault_not_a_killed_process(tmp_path):
    # SIGXFSZ's default action kills the process (with the axes moving); CPython ignores it,
    # but a parent or an embedding program may restore the default: the CLI ignores it itself
    # for as long as a command runs (was: killed by SIGXFSZ, -25, the run left 'running')
    out = tmp_path / "runs"
    launcher = [sys.executable, "-c", "import signal, sys; signal.signal(signal.SIGXFSZ, "
                "signal.SIG_DFL); from bench.cli import main; sys.exit(main(sys.argv[1:]))"]
    p = _limited_scan(out, 200_000, python=launcher)
    assert p.returncode != -signal.SIGXFSZ, "killed by SIGXFSZ"
    line = _check_storage_fault_exit(p, out / "runlog.sqlite")
    assert _run_row(out / "runlog.sqlite", 1)[0] in ("aborted", "running"), line


def test_a_scan_into_a_log_on_read_only_storage_exits_4_before_anything_moves(intact, tmp_path):
    log, _ = intact
    src, mnt = tmp_path / "src", tmp_path / "ro"
    src.mkdir()
    mnt.mkdir()
    shutil.copy(log, src / "runlog.sqlite")
    before = (src / "runlog.sqlite").read_bytes()
    bench = f"{sys.executable} -m bench.cli scan {POINT}"
    script = (f"mount --bind {src} {mnt} && mount -o remount,bind,ro {mnt} && "
              f"! touch {mnt}/probe 2>/dev/null && "
              f"{{ {bench} --out {mnt}; echo rc=$?; {bench} --out {mnt} --resume 1; echo rc=$?; "
              f"{bench} --out {mnt}/new; echo rc=$?; }}")
    probe = subprocess.run(["unshare", "-m", "true"], capture_output=True)
    if probe.returncode != 0:
        pytest.skip(f"no private mount namespace here: {probe.stderr.decode().strip()}")
    p = subprocess.run(["unshare", "-m", "sh", "-c", script], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert p.stdout.split() == ["rc=4", "rc=4", "rc=4"], p.stdout + p.stderr  # no "run N:" line
    assert p.stderr.splitlines() == [
        f"bench: storage fault: {mnt}/runlog.sqlite: unable to open database file (opening it "
        f"for writing); the file system is mounted read-only"] * 2 + [
        f"bench: storage fault: {mnt}/new: Read-only file system (creating the output folder)"]
    assert (src / "runlog.sqlite").read_bytes() == before  # nothing written, no run started


def test_a_scan_whose_stdout_is_on_a_full_disk_exits_with_its_verdict_not_a_traceback(tmp_path):
    # `bench scan ... > result.txt` on the disk that filled up: the result line cannot be
    # written; the log holds the result and the exit code is the verdict's (was: a traceback
    # from the final print, exit 1 whatever the verdict)
    out = tmp_path / "runs"
    with open("/dev/full", "w") as full:
        p = subprocess.run([sys.executable, "-m", "bench.cli", "scan", str(POINT), "--out", str(out)],
                           cwd=ROOT, stdout=full, stderr=subprocess.PIPE, text=True, timeout=120,
                           stdin=subprocess.DEVNULL)
    assert "Traceback" not in p.stderr, p.stderr
    assert p.returncode == 0, p.stderr  # the point scene passes on the simulated rig
    assert _run_row(out / "runlog.sqlite", 1) == ("completed", None)
