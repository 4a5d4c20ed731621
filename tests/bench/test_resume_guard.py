"""`bench scan --resume RUN` refuses a run another live process is still running (two
processes must never drive one bench through one run); a run whose process died resumes."""
import os
import subprocess
import sys
import time
from pathlib import Path

from bench.cli import main
from bench.store.runlog import RunLog

ROOT = Path(__file__).resolve().parents[2]
POINT = ROOT / "scenes" / "point.toml"


def _wait_for(pred, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return False


def _claimed(db):
    """Run 1 exists and a live process other than this one has claimed it."""
    if not db.exists():
        return False
    with RunLog(db) as log:
        return bool(log.runs()) and log.live_owner(1) is not None


def test_resume_of_a_run_still_running_elsewhere_is_refused(tmp_path, capsys):
    out = tmp_path / "runs"
    out.mkdir()
    # the first process pauses before its first frame and stays alive
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "scan", str(POINT), "--out", str(out),
                             "--paused"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        db = out / "runlog.sqlite"
        assert _wait_for(lambda: _claimed(db)), "the first scan never started its run"
        code = main(["scan", str(POINT), "--out", str(out), "--resume", "1"])
        err = capsys.readouterr().err.strip()
        assert code == 2
        assert err == (f"bench: --resume: run 1 is still running in process {proc.pid} on this "
                       f"machine; stop it first (touch {out / 'STOP'}) or let it end")
        with RunLog(db) as log:
            assert log.run(1)["status"] == "running"
            assert log.events(1, "resumed") == []
        (out / "PAUSE").unlink()
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    with RunLog(out / "runlog.sqlite") as log:
        assert log.run(1)["status"] == "completed"
        assert log.frame_count(1) == 20


def test_a_killed_run_resumes(tmp_path, capsys):
    out = tmp_path / "runs"
    out.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "scan", str(POINT), "--out", str(out),
                             "--paused"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    db = out / "runlog.sqlite"
    try:
        assert _wait_for(lambda: _claimed(db))
    finally:
        proc.kill()
        proc.wait()
    (out / "PAUSE").unlink()
    assert main(["scan", str(POINT), "--out", str(out), "--resume", "1"]) == 0
    with RunLog(db) as log:
        assert log.run(1)["status"] == "completed"
        assert log.frame_count(1) == 20
        assert len(log.events(1, "resumed")) == 1


def test_live_owner_ignores_this_process_and_dead_or_reused_pids(tmp_path):
    with RunLog(tmp_path / "l.sqlite") as log:
        rid = log.start_run(scene_path="s", scene_text="x", rig_text="r")
        assert log.live_owner(rid) is None          # never claimed
        log.claim(rid)
        assert log.live_owner(rid) is None          # claimed by this very process
        # a claim by another live process: our parent (pytest's launcher or the shell)
        ppid = os.getppid()
        stat = Path(f"/proc/{ppid}/stat").read_text()
        started = int(stat[stat.rindex(")") + 2:].split()[19])
        import json
        import socket
        claim = {"host": socket.gethostname(), "pid": ppid, "started": started}
        log._db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (f"owner:{rid}", json.dumps(claim)))
        assert log.live_owner(rid) == ppid
        claim["started"] = started + 1              # same pid, another process: reused pid
        log._db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (f"owner:{rid}", json.dumps(claim)))
        assert log.live_owner(rid) is None
