"""Signals and closed streams around a real ``bench scan`` process on the simulated rig:
SIGTERM, SIGHUP (a dropped terminal or ssh session) and SIGQUIT at seeded moments from
the program's first line (imports still under way) to mid-run always give exit 130 with one line and no traceback, and never leave a run
``running``; with stdout and stderr on /dev/full the run still completes and is marked so."""
from __future__ import annotations

import random
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCENE = Path(__file__).resolve().parent / "scenes" / "crash_box.toml"
SEED = 20261217


def _catches(pid: int, sig: signal.Signals) -> bool:
    """Whether process ``pid`` has a handler for ``sig`` (its SigCgt mask in /proc)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    mask = int(next(ln.split()[1] for ln in status.splitlines() if ln.startswith("SigCgt:")), 16)
    return bool(mask >> (int(sig) - 1) & 1)


def _runs(db: Path) -> list[tuple]:
    if not db.exists():
        return []
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5.0)
    try:
        return con.execute("SELECT id, status, reason FROM runs").fetchall()
    finally:
        con.close()


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT])
def test_stop_signal_at_any_moment_exits_130_and_leaves_no_run_running(tmp_path, sig):
    rnd = random.Random(f"{SEED}-{sig.name}")
    for trial in range(4):
        out = tmp_path / f"t{trial}"
        delay = rnd.uniform(0.0, 1.2)  # imports, rig start-up, homing, frames
        p = subprocess.Popen([sys.executable, "-m", "bench.cli", "scan", str(SCENE), "--out",
                              str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)
        # from the program's first line on (before it, the interpreter itself is starting:
        # no Python program can catch a signal there)
        deadline = time.monotonic() + 30
        while not _catches(p.pid, sig) and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.001)
        time.sleep(delay)
        p.send_signal(sig)
        so, se = p.communicate(timeout=60)
        runs = _runs(out / "runlog.sqlite")
        if p.returncode == 0:  # the scan ended before the signal came: nothing to stop
            assert [r[1] for r in runs] == ["completed"], (delay, runs)
            continue
        assert p.returncode == 130, (delay, p.returncode, se)
        assert "Traceback" not in se, se
        assert se.splitlines()[-1].startswith("bench: ") or "aborted" in se, se
        # aborted by the signal; or completed when it came after the run was marked finished
        assert all((status, reason) in (("aborted", f"stopped by {sig.name}"), ("completed", None))
                   for _, status, reason in runs), (delay, runs)


@pytest.mark.slow
def test_scan_with_stdout_and_stderr_on_dev_full_completes(tmp_path):
    out = tmp_path / "out"
    with open("/dev/full", "w") as full:
        p = subprocess.run([sys.executable, "-m", "bench.cli", "scan", str(SCENE), "--out",
                            str(out)], cwd=ROOT, stdout=full, stderr=full, timeout=120,
                           stdin=subprocess.DEVNULL)
    runs = _runs(out / "runlog.sqlite")
    assert [r[1] for r in runs] == ["completed"], runs
    con = sqlite3.connect(out / "runlog.sqlite")
    try:
        warn = con.execute("SELECT message FROM events WHERE kind = 'warning'").fetchall()
    finally:
        con.close()
    assert warn and "progress display lost" in warn[0][0], warn
    assert p.returncode in (0, 1)  # the verdict's code: the scan's result, not a crash


def test_a_finished_command_ignores_stop_signals_while_the_interpreter_shuts_down():
    """The interpreter's shutdown resets Python's signal handlers to the default action: a
    stop signal in that window killed a completed scan with -3 (SIGQUIT, seen in CI). Once the
    command is over, the program ignores them (nothing is left to stop); a test or a script
    calling main() keeps its own handlers."""
    code = ("import signal, sys; import bench.cli as c; c.install_early_handlers(); "
            "r = c.main(['model', 'forward', '--mirror', 'planar', '--beta', '1', '--alpha', '2']); "
            "print(r, [signal.getsignal(s) is signal.SIG_IGN for s in c._EARLY_SIGNALS])")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "0 [True, True, True, True]", out.stdout
    from bench import cli

    before = signal.getsignal(signal.SIGTERM)
    assert cli.main(["model", "forward", "--mirror", "planar", "--beta", "1", "--alpha", "2"]) == 0
    assert signal.getsignal(signal.SIGTERM) is before  # in-process: left as it was
