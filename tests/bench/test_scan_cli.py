"""`bench scan` on the default simulated rig (the real path: open_rig, emulators, drivers), in
simulated time: exit codes 0/1/2/3/130, run id first, summary last, pause, Ctrl-C, SIGKILL + resume."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.cli import main
from bench.errors import InputError
from bench.store.runlog import RunLog

ROOT = Path(__file__).resolve().parents[2]
FULL_DISK = ROOT / "scenes" / "full_disk.toml"

BOX = """
name = "box"
[mirror]
mode = "planar"
[region]
kind = "box"
ew_min_deg = -2.0
ew_max_deg = 2.0
ns_min_deg = -1.0
ns_max_deg = 1.0
[frame]
ew_deg = 1.0
ns_deg = 1.0
[settle]
kind = "dwell"
dwell_s = 0.01
[lost_steps]
threshold_counts = 400
[criteria]
max_urad = {max_urad}
max_rotation_urad = 1000.0
"""


def box(tmp_path, max_urad):
    p = tmp_path / f"box_{max_urad:g}.toml"
    p.write_text(BOX.format(max_urad=max_urad))
    return p


def bench(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "bench.cli", *map(str, args)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_full_disk_on_the_default_simulated_rig(tmp_path):
    p = bench("scan", FULL_DISK, "--out", tmp_path)
    out, err = p.communicate(timeout=120)
    lines = out.strip().splitlines()
    assert lines[0] == f"run 1: full_disk, 98 frames, log {tmp_path / 'runlog.sqlite'}"
    assert len(lines) == 2
    assert lines[1].startswith("run 1 completed: 98/98 frames, truth pointing error max ")
    # the shipped pre-calibration limits hold on the simulated rig (seeded, simulated time:
    # max 130, RMS 96 µrad against 200 and 120), as the README says
    assert lines[1].endswith("; PASS (5 criteria)") and p.returncode == 0, out + err
    assert "98/98 frames" in err  # progress on stderr
    with RunLog(tmp_path / "runlog.sqlite") as log:
        row = log.run(1)
        assert (row["status"], row["planned_frames"], log.frame_count(1)) == ("completed", 98, 98)
        assert row["scene_text"] == FULL_DISK.read_text()
        assert '"driver": "modbus-drive"' in row["rig_text"]
        frames = log.frames(1)
        assert log.integrity_check() == "ok"
    # 24-bit encoders, 2 deg frames: the simulated plant's hidden errors are tens of µrad
    assert all(0.0 < f["truth_err_urad"] < 400.0 for f in frames)
    assert all(f["enc_ground_km"] is None or 0.0 <= f["enc_ground_km"] < 50.0 for f in frames)
    assert sum(1 for f in frames if f["kind"] == "space") == 2
    # simulated time: the scan lasts about the planner's estimate, not the wall time
    assert 10.0 < sum(f["t_read"] - f["t_start"] for f in frames) < 60.0
    # its report: a geostationary scene has ground errors; its criteria ask for the 99.73 %
    assert main(["report", "1", "--log", str(tmp_path / "runlog.sqlite"), "--plots", "quiver,trace"]) == 0
    import json
    doc = json.loads((tmp_path / "report-1" / "summary.json").read_text())
    # Earth points exist where the frame centre sees the Earth: not the space looks, nor
    # limb frames whose centre is off the disk
    import numpy as np
    from bench.model import earth_point
    from bench.scene.config import load_scene
    pred = np.array([[f[f"pred_los_{c}"] for c in "xyz"] for f in frames])
    lat, _ = earth_point(pred, load_scene(FULL_DISK).sub_lon)
    on_disk = int(np.isfinite(lat).sum())
    assert 50 < on_disk < 96
    assert doc["summary"]["ground_km"]["n"] == on_disk
    assert 0.0 < doc["summary"]["ground_km"]["max"] < 200.0  # km: grows towards the limb
    assert doc["summary"]["pointing_urad"]["p9973"] is not None
    assert doc["verdict"]["passed"] is True
    assert [c["name"] for c in doc["verdict"]["checks"]] == [
        "max_urad", "rms_urad", "p9973_urad", "max_rotation_urad", "max_frame_time_s"]
    assert sorted(doc["files"]) == ["frames", "quiver", "summary", "trace"]


def test_exit_0_when_criteria_hold_and_1_when_they_fail(tmp_path, capsys):
    assert main(["scan", str(box(tmp_path, 10000.0)), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("run 1: box, 15 frames, log ")
    assert out[1].startswith("run 1 completed: 15/15 frames") and out[1].endswith("PASS (2 criteria)")
    assert main(["scan", str(box(tmp_path, 0.5)), "--out", str(tmp_path)]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("run 2: box")
    assert "FAIL: max pointing error " in out[1] and out[1].endswith("> 0.5 µrad")


def test_bad_input_exits_2_with_one_line(tmp_path, capsys):
    assert main(["scan", str(tmp_path / "nope.toml"), "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err == f"bench: {tmp_path / 'nope.toml'}: no such file\n"
    bad = tmp_path / "bad.toml"
    bad.write_text(BOX.format(max_urad=10.0).replace("dwell_s = 0.01", "dwell_s = -1"))
    assert main(["scan", str(bad), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"bench: {bad}:settle.dwell_s: ") and err.count("\n") == 1
    # resuming from a folder with no log: said so, and nothing is created there
    fresh = tmp_path / "fresh"
    assert main(["scan", str(box(tmp_path, 10.0)), "--out", str(fresh), "--resume", "7"]) == 2
    assert capsys.readouterr().err == (f"bench: --resume: no run log {fresh / 'runlog.sqlite'} "
                                       f"to resume run 7 from\n")
    assert not fresh.exists()
    with RunLog(tmp_path / "runlog.sqlite") as log:
        log.start_run(scene_path="s.toml", scene_text="t", rig_text="r")
    assert main(["scan", str(box(tmp_path, 10.0)), "--out", str(tmp_path), "--resume", "7"]) == 2
    assert capsys.readouterr().err == f"bench: --resume: no run 7 in {tmp_path / 'runlog.sqlite'}\n"
    with pytest.raises(SystemExit) as exc:
        main(["scan", str(box(tmp_path, 10.0)), "--resume", "x"])
    assert exc.value.code == 2


def test_device_fault_exits_3_and_marks_the_run_aborted(tmp_path, capsys):
    rig = tmp_path / "rig.toml"
    rig.write_text((ROOT / "rigs" / "sim.toml").read_text()
                   + '\n[faults."encoder.ns"]\ndisconnect = 0.05\n')
    code = main(["scan", str(FULL_DISK), "--rig", str(rig), "--out", str(tmp_path)])
    assert code == 3
    out = capsys.readouterr().out.splitlines()
    assert out[-1].startswith("run 1 aborted: ")
    assert "device fault: encoder.ns [unit 3" in out[-1]
    with RunLog(tmp_path / "runlog.sqlite") as log:
        row = log.run(1)
        assert row["status"] == "aborted" and row["reason"].startswith("device fault: encoder.ns")
        kinds = [e["kind"] for e in log.events(1)]
        assert "fault" in kinds and "abort" in kinds
        assert 0 < log.frame_count(1) < 98


def _wait_for(stream, prefix, timeout=60.0):
    t0 = time.monotonic()
    seen = []
    while time.monotonic() - t0 < timeout:
        line = stream.readline()
        if not line:
            break
        seen.append(line)
        if line.startswith(prefix):
            return line
    raise AssertionError(f"no line starting {prefix!r}; got {seen}")


def test_pause_then_ctrl_c_aborts_then_resume_completes(tmp_path):
    p = bench("scan", box(tmp_path, 10000.0), "--out", tmp_path, "--paused")  # before frame 1
    try:
        _wait_for(p.stderr, "paused: remove ")
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        p.kill() if p.poll() is None else None
    assert p.returncode == 130, out + err
    assert out.splitlines()[-1].startswith("run 1 aborted: 0/15 frames")
    with RunLog(tmp_path / "runlog.sqlite") as log:
        row = log.run(1)
        assert (row["status"], row["reason"]) == ("aborted", "stopped by SIGINT")
        assert [e["kind"] for e in log.events(1) if e["kind"] != "baseline"] == ["pause", "abort"]
    (tmp_path / "PAUSE").unlink()
    p = bench("scan", box(tmp_path, 10000.0), "--out", tmp_path, "--resume", 1)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, out + err
    lines = out.splitlines()
    assert lines[0].startswith("run 1: resumed, 0/15 frames already logged")
    assert lines[-1].startswith("run 1 completed: 15/15 frames")


@pytest.mark.parametrize("name", ["STOP", "PAUSE"])
def test_a_control_file_left_from_before_the_run_is_refused(tmp_path, capsys, name):
    """A STOP or PAUSE already in the folder is not this run's: exit 2 naming it and how to
    clear it, before the rig opens and with no run logged (was: a leftover STOP stopped every
    later scan at once with exit 130 and a 0-frame aborted run)."""
    (tmp_path / name).touch()
    assert main(["scan", str(box(tmp_path, 10000.0)), "--out", str(tmp_path)]) == 2
    cap = capsys.readouterr()
    line, = cap.err.splitlines()
    assert line.startswith(f"bench: {tmp_path / name}: a {name} file is already there")
    assert line.endswith(f"remove it to start (rm {tmp_path / name})") and cap.out == ""
    assert not (tmp_path / "runlog.sqlite").exists()
    (tmp_path / name).unlink()
    assert main(["scan", str(box(tmp_path, 10000.0)), "--out", str(tmp_path)]) == 0


def test_stop_file_exits_130(tmp_path, capsys):
    p = bench("scan", box(tmp_path, 10000.0), "--out", tmp_path, "--paused")
    try:
        _wait_for(p.stderr, "paused: remove ")
        (tmp_path / "STOP").touch()
        out, err = p.communicate(timeout=60)
    finally:
        p.kill() if p.poll() is None else None
    assert p.returncode == 130, out + err
    assert out.splitlines()[-1].startswith("run 1 aborted: 0/15 frames")
    with RunLog(tmp_path / "runlog.sqlite") as log:
        assert log.run(1)["reason"] == f"stopped by STOP file {tmp_path / 'STOP'}"


def test_sigkill_mid_run_then_resume_logs_each_frame_once(tmp_path):
    p = bench("scan", FULL_DISK, "--out", tmp_path)
    try:
        _wait_for(p.stderr, "18/98 frames")
    finally:
        os.kill(p.pid, signal.SIGKILL)
        p.communicate(timeout=30)
    with RunLog(tmp_path / "runlog.sqlite") as log:
        assert log.integrity_check() == "ok"
        assert log.run(1)["status"] == "running"  # killed: nobody could mark it
        n = log.frame_count(1)
    if n == 98:
        pytest.skip("the run finished before the kill landed")
    assert n >= 18
    p = bench("scan", FULL_DISK, "--out", tmp_path, "--resume", 1)
    out, err = p.communicate(timeout=120)
    assert p.returncode in (0, 1), out + err
    assert out.splitlines()[0].startswith(f"run 1: resumed, {n}/98 frames already logged")
    with RunLog(tmp_path / "runlog.sqlite") as log:
        assert log.frame_count(1) == 98
        assert len(log.done_keys(1)) == 98
        assert log.run(1)["status"] == "completed"
        ev = [e for e in log.events(1) if e["kind"] == "resumed"]
        assert len(ev) == 1 and "previous status running" in ev[0]["message"]


def test_scan_loads_only_what_the_rig_and_scene_need(tmp_path):
    code = ("import sys; from bench.cli import main; c = main(['scan', sys.argv[1], '--out', sys.argv[2]]); "
            "print(c, sorted(m for m in ('can', 'canopen', 'serial', 'pymodbus', 'matplotlib', 'shapely.plotting') "
            "if m in sys.modules))")
    p = subprocess.run([sys.executable, "-c", code, str(box(tmp_path, 10000.0)), str(tmp_path)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    # the default rig: Modbus TCP drives and encoders, a serial autocollimator; no CAN, no plots
    assert p.stdout.splitlines()[-1] == "0 ['pymodbus', 'serial']", p.stdout + p.stderr


def test_output_folder_that_cannot_be_made_exits_2_before_any_run(tmp_path, capsys):
    # a file where the folder should be (was: NotADirectoryError, a traceback)
    (tmp_path / "afile").write_text("")
    out = tmp_path / "afile" / "runs"
    assert main(["scan", str(box(tmp_path, 10000.0)), "--out", str(out)]) == 2
    assert capsys.readouterr().err == f"bench: {out}: cannot create the output folder: Not a directory\n"
    with RunLog(tmp_path / "log.sqlite") as log:
        log.start_run(scene_path="s.toml", scene_text="t", rig_text="r")
    assert main(["report", "1", "--log", str(tmp_path / "log.sqlite"), "--out", str(out)]) == 2
    assert capsys.readouterr().err == f"bench: {out}: cannot create the report folder: Not a directory\n"


def test_run_scene_leaves_the_callers_options_alone(tmp_path):
    # one EngineOptions for two runs in two folders: each run watches its own folder's
    # STOP file (was: the first run's folder was written into the caller's object)
    from bench.run.engine import EngineOptions
    from bench.run.session import run_scene

    opt = EngineOptions(handle_signals=False)
    first = run_scene(box(tmp_path, 10000.0), out_dir=tmp_path / "a", options=opt)
    assert first.status == "completed" and opt.control_dir is None and opt.progress is None
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "STOP").touch()
    with pytest.raises(InputError) as exc:  # b's own STOP file is the one looked at
        run_scene(box(tmp_path, 10000.0), out_dir=tmp_path / "b", options=opt)
    assert exc.value.where == str(tmp_path / "b" / "STOP")


def test_the_log_records_the_rig_that_ran(tmp_path):
    # a rig built from a dict has no file: its own configuration is logged (was: the
    # built-in default rig's text, whatever the rig really was)
    import copy
    import json

    from bench.scene.config import DEFAULT_RIG, load_rig, rig_from_dict
    from bench.run.session import rig_text_of, run_scene

    d = copy.deepcopy(DEFAULT_RIG)
    d["name"], d["seed"] = "seed7", 7
    cfg = rig_from_dict(d, "made-in-a-script")
    res = run_scene(box(tmp_path, 10000.0), out_dir=tmp_path, rig_cfg=cfg)
    with RunLog(tmp_path / "runlog.sqlite") as log:
        logged = json.loads(log.run(res.run_id)["rig_text"])
    assert (logged["name"], logged["seed"], logged["path"]) == ("seed7", 7, "made-in-a-script")
    assert json.loads(rig_text_of(load_rig(None))) == DEFAULT_RIG
