"""Two processes, one folder: the liveness check and the claim of a run are one write
transaction, so two scans or two resumes started together can never both drive the bench.
Forced interleavings: one claimant is held inside its transaction, after its check, while the
other tries; then real ``bench scan`` processes started back to back and at the same moment.
A resume on another rig (another parsed rig, not another file) is refused."""
from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from bench.store import claims
from bench.cli import main
from bench.store.runlog import RunBusy, RunLog

ROOT = Path(__file__).resolve().parents[2]
POINT = ROOT / "scenes" / "point.toml"


@pytest.fixture
def two_processes():
    """Identities (host, pid, start time) of two live processes other than this one."""
    procs = [subprocess.Popen(["sleep", "60"]) for _ in range(2)]
    try:
        ids = []
        for p in procs:
            for _ in range(200):
                started = claims.process_started(p.pid)
                if started is not None:
                    break
                time.sleep(0.005)
            ids.append({"host": claims.this_process()["host"], "pid": p.pid, "started": started})
        yield ids
    finally:
        for p in procs:
            p.kill()
            p.wait()


def _held(monkeypatch, holder: RunLog, checked: threading.Event, go: threading.Event):
    """Make ``holder`` wait inside its claim transaction, right after its liveness check."""
    real = RunLog._refuse_live_runs

    def refuse_then_wait(self):
        real(self)
        if self is holder:
            checked.set()
            assert go.wait(10)

    monkeypatch.setattr(RunLog, "_refuse_live_runs", refuse_then_wait)


def _race(monkeypatch, first, second, a_call, b_call):
    checked, go = threading.Event(), threading.Event()
    _held(monkeypatch, first, checked, go)
    results = {}

    def run(name, call):
        try:
            results[name] = call()
        except RunBusy as exc:
            results[name] = exc

    ta = threading.Thread(target=run, args=("a", a_call))
    ta.start()
    assert checked.wait(10)
    tb = threading.Thread(target=run, args=("b", b_call))
    tb.start()
    tb.join(0.3)
    assert tb.is_alive(), "the second claimant did not wait for the first's transaction"
    go.set()
    ta.join(10)
    tb.join(10)
    return results


def test_two_resumes_interleaved_at_the_worst_moment_one_wins(tmp_path, monkeypatch, two_processes):
    db = tmp_path / "runlog.sqlite"
    with RunLog(db) as log:
        rid = log.start_run(scene_path="s", scene_text="s", rig_text="r", planned_frames=3)
        log.finish(rid, "aborted", "killed")
    a, b = RunLog(db), RunLog(db)
    a._me, b._me = two_processes
    try:
        res = _race(monkeypatch, a, b, lambda: a.claim(rid, status="running"),
                    lambda: b.claim(rid, status="running"))
    finally:
        a.close()
        b.close()
    assert res["a"] is None
    assert isinstance(res["b"], RunBusy) and res["b"].pid == two_processes[0]["pid"]
    with RunLog(db) as log:
        assert log.live_owner(rid) == two_processes[0]["pid"]


def test_two_new_scans_interleaved_at_the_worst_moment_one_starts(tmp_path, monkeypatch,
                                                                  two_processes):
    db = tmp_path / "runlog.sqlite"
    RunLog(db).close()
    a, b = RunLog(db), RunLog(db)
    a._me, b._me = two_processes
    start = dict(scene_path="s", scene_text="s", rig_text="r", planned_frames=3, claim=True)
    try:
        res = _race(monkeypatch, a, b, lambda: a.start_run(**start), lambda: b.start_run(**start))
    finally:
        a.close()
        b.close()
    assert res["a"] == 1 and isinstance(res["b"], RunBusy) and res["b"].run_id == 1
    with RunLog(db) as log:
        assert [r["id"] for r in log.runs()] == [1]  # the refused one created nothing


def test_a_claim_by_a_dead_process_does_not_count(tmp_path, two_processes):
    db = tmp_path / "runlog.sqlite"
    a = RunLog(db)
    a._me = two_processes[0]
    rid = a.start_run(scene_path="s", scene_text="s", rig_text="r", claim=True)
    a.close()
    subprocess.run(["kill", "-9", str(two_processes[0]["pid"])], check=True)
    time.sleep(0.05)
    with RunLog(db) as log:
        assert log.live_runs() == [] and log.live_owner(rid) is None  # a zombie is dead
        log.claim(rid, status="running")  # taken over: the owner is gone


def _bench(*args, out: Path):
    return subprocess.Popen([sys.executable, "-m", "bench.cli", "scan", *map(str, args),
                             "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL)


def _wait_claimed(db: Path, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if db.exists():
            with RunLog(db) as log:
                if log.live_runs():
                    return log.live_runs()[0]
        time.sleep(0.02)
    raise AssertionError("no live run")


@pytest.mark.slow
def test_a_second_scan_into_a_folder_with_a_live_run_exits_2_naming_it(tmp_path, capsys):
    out = tmp_path / "runs"
    first = _bench(POINT, "--paused", out=out)
    try:
        rid, pid = _wait_claimed(out / "runlog.sqlite")
        assert pid == first.pid
        assert main(["scan", str(POINT), "--out", str(out)]) == 2
        line, = capsys.readouterr().err.splitlines()
        assert line == (f"bench: {out}: run {rid} is running in process {pid} on this machine, "
                        f"and this folder's STOP, PAUSE and 'last' are that run's: give this scan "
                        f"another --out, or stop that run first (touch {out / 'STOP'})")
        (out / "PAUSE").unlink()
        so, se = first.communicate(timeout=60)
        assert first.returncode == 0, se
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    with RunLog(out / "runlog.sqlite") as log:
        assert [r["status"] for r in log.runs()] == ["completed"]


@pytest.mark.slow
def test_scans_and_resumes_started_at_the_same_moment_never_both_run(tmp_path):
    """Back to back, over several trials: of two new scans one starts and one exits 2; of two
    resumes of one killed run one resumes it (one ``resumed`` event) and one exits 2."""
    for trial in range(3):
        out = tmp_path / f"new{trial}"
        procs = [_bench(POINT, "--paused", out=out) for _ in range(2)]
        try:
            _wait_claimed(out / "runlog.sqlite")
            codes = []
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and all(p.poll() is None for p in procs):
                time.sleep(0.02)
            loser = next(p for p in procs if p.poll() is not None)
            winner = next(p for p in procs if p is not loser)
            assert loser.returncode == 2, loser.communicate()[1]
            (out / "PAUSE").unlink()
            winner.communicate(timeout=60)
            codes = sorted(p.returncode for p in procs)
            assert codes == [0, 2], codes
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
        with RunLog(out / "runlog.sqlite") as log:
            assert [r["status"] for r in log.runs()] == ["completed"]

    out = tmp_path / "resume"
    victim = _bench(POINT, "--paused", out=out)
    _wait_claimed(out / "runlog.sqlite")
    victim.kill()
    victim.wait()
    (out / "PAUSE").unlink()
    for trial in range(3):
        procs = [_bench(POINT, "--resume", 1, out=out) for _ in range(2)]
        for p in procs:
            p.communicate(timeout=60)
        with RunLog(out / "runlog.sqlite") as log:
            resumed = len(log.events(1, "resumed"))
            status = log.run(1)["status"]
        codes = sorted(p.returncode for p in procs)
        assert codes == [0, 2], (trial, codes, [p.stderr for p in procs])
        assert resumed == 1 and status == "completed"
        # make it resumable again for the next trial
        with RunLog(out / "runlog.sqlite") as log:
            log._db.execute("DELETE FROM frames WHERE run_id = 1 AND idx >= 10")
            log._db.execute("DELETE FROM events WHERE run_id = 1 AND kind = 'resumed'")
            log.set_status(1, "aborted", "trial")


def test_resume_on_another_rig_is_refused_but_a_reformatted_copy_is_the_same_rig(tmp_path, capsys):
    out = tmp_path / "runs"
    rig = tmp_path / "sim.toml"
    shutil.copy(ROOT / "rigs" / "sim.toml", rig)
    scene = tmp_path / "point.toml"
    scene.write_text(POINT.read_text())
    assert main(["scan", str(scene), "--rig", str(rig), "--out", str(out)]) == 0
    with RunLog(out / "runlog.sqlite") as log:
        log._db.execute("DELETE FROM frames WHERE run_id = 1 AND idx >= 5")
        log.set_status(1, "aborted", "killed")
    other = tmp_path / "other.toml"
    other.write_text(rig.read_text().replace("seed = 1", "seed = 7"))
    capsys.readouterr()
    assert main(["scan", str(scene), "--rig", str(other), "--out", str(out), "--resume", "1"]) == 2
    line, = capsys.readouterr().err.splitlines()
    assert line.startswith("bench: --resume: run 1 ran on another rig") and str(other) in line
    # the same rig, reformatted, with comments, under another name: the same rig
    same = tmp_path / "renamed.toml"
    same.write_text("# a comment\n\n" + rig.read_text().replace(" = ", "   =   ") + "\n# end\n")
    assert main(["scan", str(scene), "--rig", str(same), "--out", str(out), "--resume", "1"]) == 0
    with RunLog(out / "runlog.sqlite") as log:
        assert log.frame_count(1) == 20
