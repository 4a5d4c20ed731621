"""The run engine against an in-memory double of the drivers' interfaces, driven by fakes.plant
in simulated time: frames, settle rules, pause/stop files, signals, device faults, lost steps,
resume."""
from __future__ import annotations

import io
import math
import os
import signal
from pathlib import Path

import pytest

from bench.cli.exits import exit_code
from bench.scene.config import load_scene, rig_from_dict
from bench.run.engine import STOP_SIGNALS, Engine, EngineOptions
from bench.errors import InputError
from bench.scene.planner import make_plan
from bench.store.runlog import RunLog
from drivers.base import Axis, AxisStatus, Encoder, EncoderReading, TruthReading, TruthSensor
from drivers.errors import DeviceTimeout
from timebase.clock import SimClock
from fakes.plant import AxisConfig as PlantAxisConfig
from fakes.plant import Plant, PlantConfig

RIG = {
    "name": "double", "simulated": True, "seed": 3, "clock": "sim",
    "axes": {r: {"driver": "modbus-drive", "steps_per_rev": 51200, "gear_ratio": 25,
                 "soft_limits_deg": [-15.0, 15.0],
                 "params": {"profile": "leadshine_cs2rs", "unit": u}}
             for r, u in (("ns", 1), ("ew", 2))},
    "encoders": {r: {"driver": "modbus-encoder", "counts_per_rev": 2 ** 20,
                     "params": {"profile": "briter_multiturn", "unit": u}}
                 for r, u in (("ns", 3), ("ew", 4))},
    "truth": {"driver": "elcomat"},
}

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
{settle}
[lost_steps]
threshold_counts = 60
action = "{action}"
[criteria]
max_urad = {max_urad}
"""


class DAxis(Axis):
    def __init__(self, role, plant, hooks):
        self.name, self.ax, self.clock, self.hooks = f"axis_{role}", plant.axes[role], plant.clock, hooks
        self.moves = 0
        self.stops = 0

    def enable(self):
        self.ax.enable()

    def disable(self):
        self.ax.disable()

    def home(self):
        self.ax.clear_fault()
        self.ax.home()

    def move_to(self, steps):
        self.moves += 1
        if self.hooks.get("move", lambda *a: None)(self, self.moves) == "drop":
            return  # the drive acknowledges and does nothing
        self.ax.move_to(steps)

    def stop(self):
        self.stops += 1
        if self.hooks.get("stop_raises") == self.name:
            raise DeviceTimeout(self.name, "no answer", "stop")
        self.ax.stop()

    def status(self):
        return AxisStatus(self.ax.position, self.ax.moving, self.ax.enabled, self.ax.homed,
                          self.ax.fault if self.hooks.get("report_faults", True) else None,
                          self.clock.now())


class DEncoder(Encoder):
    def __init__(self, role, plant):
        self.name, self.ax, self.clock = f"enc_{role}", plant.axes[role], plant.clock

    def read(self):
        return EncoderReading(self.ax.encoder_counts(), self.clock.now())


class DTruth(TruthSensor):
    name = "truth"

    def __init__(self, plant):
        self.plant = plant

    def read(self):
        ew, ns = self.plant.truth()
        return TruthReading(ew, ns, self.plant.clock.now())


class DRig:
    def __init__(self, hooks=None, truth=True, noise=1.3, rig=None):
        self.config = rig_from_dict(rig or RIG, "double.toml")
        ax = PlantAxisConfig(steps_per_rev=51200, gear_ratio=25, encoder_counts_per_rev=2 ** 20,
                             encoder_noise_counts=noise)
        self.plant = Plant(PlantConfig(ns=ax, ew=ax), clock=SimClock(), seed=3)
        self.clock = self.plant.clock
        hooks = hooks or {}
        self.axes = {r: DAxis(r, self.plant, hooks) for r in ("ns", "ew")}
        self.encoders = {r: DEncoder(r, self.plant) for r in ("ns", "ew")}
        self.truth = DTruth(self.plant) if truth else None


def scene_file(tmp_path, settle='[settle]\nkind = "dwell"\ndwell_s = 0.01', action="abort",
               max_urad=1000.0):
    p = tmp_path / "box.toml"
    p.write_text(BOX.format(settle=settle, action=action, max_urad=max_urad))
    return p


def run(tmp_path, rig=None, resume=None, log=None, opt=None, **scene_kw):
    path = scene_file(tmp_path, **scene_kw)
    scene = load_scene(path)
    rig = rig or DRig()
    plan = make_plan(scene, rig.config)
    opt = opt or EngineOptions(control_dir=tmp_path)
    own = log is None
    log = log or RunLog(tmp_path / "runlog.sqlite")
    try:
        eng = Engine(scene, plan, rig, log, scene_text=path.read_text(), rig_text="double", options=opt)
        res = eng.run(resume=resume)
        events = [e for e in log.events(res.run_id) if e["kind"] != "baseline"]  # see below
        return res, log.frames(res.run_id), events, log.run(res.run_id), plan
    finally:
        if own:
            log.close()


def test_full_run_logs_every_frame_with_errors_and_times(tmp_path):
    res, frames, events, row, plan = run(tmp_path)
    assert len(plan.frames) == 15
    assert (res.status, exit_code(res), row["status"]) == ("completed", 0, "completed")
    assert [(f["repeat"], f["idx"]) for f in frames] == [(fr.repeat, fr.index) for fr in plan.frames]
    for f, fr in zip(frames, plan.frames):
        assert (f["cmd_steps_ns"], f["cmd_steps_ew"]) == (fr.steps_ns, fr.steps_ew)
        assert f["target_ew"] == pytest.approx(fr.ew, abs=1e-15)
        # the plant's hidden errors are 10-50 µrad per term: errors are real but bounded
        assert 0.0 < f["enc_err_urad"] < 300.0
        assert 0.0 < f["truth_err_urad"] < 500.0
        assert f["truth_err_urad"] != pytest.approx(f["enc_err_urad"], rel=1e-3)
        assert f["settle_s"] == pytest.approx(0.01, abs=1e-9)  # the dwell, on the sim clock
        assert f["t_moved"] > f["t_start"] and f["settle_ok"] == 1
        assert abs(f["lost_steps_ns"]) < 60 and abs(f["lost_steps_ew"]) < 60
        assert f["enc_ground_km"] is None  # a box scene has no Earth points
        assert math.hypot(f["enc_err_ew_urad"], f["enc_err_ns_urad"]) == pytest.approx(
            f["enc_err_urad"], rel=0.02)
    assert res.summary["source"] == "truth"
    assert res.summary["pointing_urad"]["n"] == 15
    assert res.summary["pointing_urad"]["max"] == pytest.approx(max(f["truth_err_urad"] for f in frames))
    assert [e["kind"] for e in events] == []
    with RunLog(tmp_path / "runlog.sqlite") as log:
        base = log.events(res.run_id, "baseline")
    # after homing, the encoders' constant offset from the commanded steps is measured once
    assert len(base) == 1 and base[0]["message"].startswith("encoder minus commanded at (0, 0): ")
    assert res.verdict.passed and res.verdict.checks[0].name == "max_urad"
    assert res.timing.frames == 15 and res.timing.device_s > 0


def test_failed_criteria_exit_1_with_reason(tmp_path):
    res, *_ = run(tmp_path, max_urad=0.5)
    assert (res.status, exit_code(res), res.passed) == ("completed", 1, False)
    assert res.verdict.reasons[0].startswith("max pointing error ")
    assert res.verdict.reasons[0].endswith("> 0.5 µrad")


def test_without_truth_sensor_the_encoders_are_judged(tmp_path):
    res, frames, *_ = run(tmp_path, rig=DRig(truth=False))
    assert res.summary["source"] == "encoder"
    assert all(f["truth_err_urad"] is None and f["meas_los_x"] is None for f in frames)
    assert res.summary["pointing_urad"]["max"] == pytest.approx(max(f["enc_err_urad"] for f in frames))


def test_encoder_settle_rule_logs_samples(tmp_path):
    settle = '[settle]\nkind = "encoder"\ncounts = 8\ntimeout_s = 0.5'
    path = scene_file(tmp_path, settle=settle)
    res, frames, events, _, _ = run(tmp_path, settle=settle)
    assert res.status == "completed" and events == []
    assert all(f["settle_ok"] == 1 for f in frames)
    with RunLog(tmp_path / "runlog.sqlite") as log:
        s = log.samples(res.run_id, 0, 0)
    assert len(s) >= 3
    last = s[-3:]
    assert max(x[3] for x in last) - min(x[3] for x in last) <= 8
    assert frames[0]["settle_s"] >= 0.004 - 1e-12  # three samples 2 ms apart
    assert path.exists()


def test_encoder_settle_timeout_flags_the_frame(tmp_path):
    settle = '[settle]\nkind = "encoder"\ncounts = 0\ntimeout_s = 0.01'
    res, frames, events, _, _ = run(tmp_path, rig=DRig(noise=6.0), settle=settle)
    assert res.status == "completed"
    assert all(f["settle_ok"] == 0 for f in frames)
    assert all(f["settle_s"] == pytest.approx(0.01, abs=0.0021) for f in frames)
    kinds = [e["kind"] for e in events]
    assert kinds == ["settle_timeout"] * 15
    assert "not stable within 0 counts after 0.01 s; frame flagged" in events[0]["message"]
    assert res.summary["settle_flagged"] == 15


class _PauseClock:
    """Operator time for a pause: removes the PAUSE file after three polls."""

    def __init__(self, pause):
        self.pause, self.sleeps = pause, 0

    def sleep(self, dt):
        self.sleeps += 1
        if self.sleeps == 3:
            self.pause.unlink()


def test_pause_file_pauses_between_frames_and_resume_redoes_nothing(tmp_path):
    pause = tmp_path / "PAUSE"
    clock = _PauseClock(pause)

    def on_move(axis, n):
        if axis.name == "axis_ns" and n == 5:
            pause.touch()  # while frame 4 (0-based) is moving

    rig = DRig(hooks={"move": on_move})
    opt = EngineOptions(control_dir=tmp_path, pause_clock=clock)
    res, frames, events, _, _ = run(tmp_path, rig=rig, opt=opt)
    assert res.status == "completed" and len(frames) == 15
    assert [e["kind"] for e in events] == ["pause", "resume"]
    assert clock.sleeps == 3
    assert rig.axes["ns"].moves == 15  # one move per frame: nothing redone
    assert len({(f["repeat"], f["idx"]) for f in frames}) == 15


def test_stop_file_stops_axes_and_aborts(tmp_path):
    def on_move(axis, n):
        if axis.name == "axis_ew" and n == 4:
            (tmp_path / "STOP").touch()

    rig = DRig(hooks={"move": on_move})
    res, frames, events, row, _ = run(tmp_path, rig=rig)
    assert (res.status, exit_code(res)) == ("aborted", 130)
    assert row["status"] == "aborted" and "STOP file" in row["reason"]
    assert len(frames) == 4  # the frame in flight finished, nothing after it
    assert rig.axes["ns"].stops == 1 and rig.axes["ew"].stops == 1
    assert events[-1]["kind"] == "abort"
    assert res.verdict.passed is False and res.verdict.reasons[0].startswith("run aborted: stopped by STOP")


@pytest.mark.parametrize("sig", STOP_SIGNALS)
def test_signal_mid_move_stops_and_marks_aborted(tmp_path, sig):
    def on_move(axis, n):
        if axis.name == "axis_ew" and n == 7:
            os.kill(os.getpid(), sig)

    before = signal.getsignal(sig)
    rig = DRig(hooks={"move": on_move})
    res, frames, events, row, _ = run(tmp_path, rig=rig)
    assert (res.status, exit_code(res), row["reason"]) == ("aborted", 130, f"stopped by {sig.name}")
    assert len(frames) == 6
    assert rig.plant.axes["ns"].moving is False or rig.axes["ns"].stops == 1
    assert rig.axes["ew"].stops == 1
    assert signal.getsignal(sig) is before  # handlers restored


def test_device_error_stops_every_axis_and_exits_3(tmp_path):
    def on_move(axis, n):
        if axis.name == "axis_ew" and n == 3:
            raise DeviceTimeout("axis_ew", "no answer after 3 tries", "move abs")

    rig = DRig(hooks={"move": on_move, "stop_raises": "axis_ns"})  # a dead ns link too
    res, frames, events, row, _ = run(tmp_path, rig=rig)
    assert (res.status, exit_code(res)) == ("aborted", 3)
    assert row["reason"] == "device fault: axis_ew [move abs]: no answer after 3 tries"
    assert len(frames) == 2
    assert rig.axes["ns"].stops == 1 and rig.axes["ew"].stops == 1  # ew stopped despite ns failing
    kinds = [e["kind"] for e in events]
    assert kinds == ["stop_failed", "fault", "abort"]  # the axes are stopped before any logging
    assert events[0]["message"] == "ns: axis_ns [stop]: no answer"


def test_axis_fault_status_is_a_device_fault(tmp_path):
    def on_move(axis, n):
        if axis.name == "axis_ns" and n == 2:
            axis.ax.inject_stall()

    res, frames, events, row, _ = run(tmp_path, rig=DRig(hooks={"move": on_move}))
    assert (res.status, exit_code(res)) == ("aborted", 3)
    assert "axis reports fault 'stall'" in row["reason"]


def _silent_stall(axis, n):
    # an open-loop drive: the rotor slips while standing, the drive does not notice
    if axis.name == "axis_ns" and n == 6:
        axis.ax.inject_stall()
        axis.ax.clear_fault()


def test_lost_steps_abort(tmp_path):
    res, frames, events, row, _ = run(tmp_path, rig=DRig(hooks={"move": _silent_stall}))
    assert (res.status, exit_code(res)) == ("aborted", 3)
    assert row["reason"].startswith("lost steps: frame 5 repeat 0: axis ns off: encoders differ from commanded steps by")
    assert len(frames) == 5
    assert [e["kind"] for e in events] == ["lost_steps", "abort"]


def test_lost_steps_rehome_recovers(tmp_path):
    rig = DRig(hooks={"move": _silent_stall})
    res, frames, events, row, _ = run(tmp_path, rig=rig, action="rehome")
    assert (res.status, exit_code(res)) == ("completed", 0)
    assert [e["kind"] for e in events] == ["lost_steps", "rehome"]
    assert len(frames) == 15
    assert all(abs(f["lost_steps_ns"]) < 60 for f in frames)
    assert rig.axes["ns"].moves == 16  # frame 5 was measured again after re-homing


def test_soft_limits_checked_before_any_motion(tmp_path):
    rig_dict = dict(RIG, axes={r: dict(RIG["axes"][r], soft_limits_deg=[-0.5, 0.5]) for r in ("ns", "ew")})
    rig = DRig(rig=rig_dict)
    with pytest.raises(InputError, match=r"beyond its soft limits \[-0.5, 0.5\] deg"):
        run(tmp_path, rig=rig)
    assert rig.axes["ns"].moves == 0 and rig.axes["ew"].moves == 0
    with RunLog(tmp_path / "runlog.sqlite") as log:
        assert log.runs() == []  # no run was started


def test_resume_skips_logged_frames_and_logs_each_once(tmp_path):
    def on_move(axis, n):
        if axis.name == "axis_ew" and n == 9:
            (tmp_path / "STOP").touch()

    res1, frames1, *_ = run(tmp_path, rig=DRig(hooks={"move": on_move}))
    assert res1.status == "aborted" and len(frames1) == 9
    (tmp_path / "STOP").unlink()
    rig2 = DRig()
    res2, frames2, events2, row2, plan = run(tmp_path, rig=rig2, resume=res1.run_id)
    assert res2.run_id == res1.run_id
    assert (res2.status, row2["status"], row2["reason"]) == ("completed", "completed", None)
    assert len(frames2) == 15
    assert [(f["repeat"], f["idx"]) for f in frames2] == [(fr.repeat, fr.index) for fr in plan.frames]
    assert frames2[:9] == frames1  # logged frames untouched
    assert rig2.axes["ns"].moves == 6  # only the 6 missing frames were measured
    kinds = [e["kind"] for e in events2]
    assert kinds == ["abort", "resumed"]
    assert events2[1]["message"].startswith("9 of 15 frames already logged; previous status aborted")
    with pytest.raises(InputError, match="already completed"):
        run(tmp_path, rig=DRig(), resume=res1.run_id)


def test_resume_refuses_another_scene(tmp_path):
    def on_move(axis, n):
        if n == 2:
            (tmp_path / "STOP").touch()

    res1, *_ = run(tmp_path, rig=DRig(hooks={"move": on_move}))
    (tmp_path / "STOP").unlink()
    with pytest.raises(InputError, match="different scene"):
        run(tmp_path, resume=res1.run_id, max_urad=5.0)
    with pytest.raises(InputError, match="no run 42"):
        run(tmp_path, resume=42)


def test_progress_lines_when_not_a_tty(tmp_path):
    import io

    buf = io.StringIO()
    opt = EngineOptions(control_dir=tmp_path, progress=buf, progress_every=5)
    res, *_ = run(tmp_path, opt=opt)
    lines = buf.getvalue().splitlines()
    assert [ln.split(" frames")[0] for ln in lines] == ["5/15", "10/15", "15/15"]
    assert "left, error " in lines[0] and lines[0].endswith(")")
    assert lines[-1].endswith(f"(max {res.summary['pointing_urad']['max']:.1f})")  # the run's worst
    assert "\r" not in buf.getvalue()


def test_progress_bar_on_a_tty(tmp_path):
    import io

    class Tty(io.StringIO):
        def isatty(self):
            return True

    buf = Tty()
    res, *_ = run(tmp_path, opt=EngineOptions(control_dir=tmp_path, progress=buf))
    text = buf.getvalue()
    assert text.startswith("\r[")
    last = text.rsplit("\r", 1)[1]
    assert last.startswith("[########################] 15/15 frames, ") and last.endswith("\x1b[K\n")
    assert text.count("\n") == 1  # one line, repainted in place


def test_sweep_rows_are_stepped_and_read_on_arrival_where_axes_cannot_take_a_speed(tmp_path):
    path = scene_file(tmp_path).read_text().replace('name = "box"', 'name = "box"\n[scan]\npattern = "sweep"')
    (tmp_path / "box.toml").write_text(path)
    scene = load_scene(tmp_path / "box.toml")
    rig = DRig()
    plan = make_plan(scene, rig.config)
    flags = [fr.settle for fr in plan.frames]
    assert flags.count(True) == 3 and len(flags) == 15  # one settle per row
    with RunLog(tmp_path / "runlog.sqlite") as log:
        res = Engine(scene, plan, rig, log, scene_text=path, rig_text="double",
                     options=EngineOptions(control_dir=tmp_path)).run()
        frames = log.frames(res.run_id)
        warn = [e["message"] for e in log.events(res.run_id, "warning")]
    for f, fl in zip(frames, flags):
        assert f["settle_s"] == (pytest.approx(0.01, abs=1e-9) if fl else 0.0)
    # the double's axes have no speed (supports_speed): the engine says it steps the rows
    assert len(warn) == 1 and "cannot sweep" in warn[0] and "stepped frame to frame" in warn[0]
    assert "the driver has no speed command" in warn[0]   # the driver's own reason, named


def test_retried_requests_become_retry_events(tmp_path):
    from drivers.base import note_retry

    def on_move(axis, n):
        if axis.name == "axis_ew" and n in (2, 5):
            note_retry(axis, DeviceTimeout("axis_ew", f"no answer (try 1 of 3), move {n}", "move abs"))

    res, frames, events, _, _ = run(tmp_path, rig=DRig(hooks={"move": on_move}))
    assert res.status == "completed" and len(frames) == 15  # absorbed faults do not stop the run
    assert [(e["kind"], e["message"]) for e in events] == [
        ("retry", "axis_ew [move abs]: no answer (try 1 of 3), move 2"),
        ("retry", "axis_ew [move abs]: no answer (try 1 of 3), move 5")]


def test_axis_standing_off_target_is_a_device_fault(tmp_path):
    def on_move(axis, n):
        if axis.name == "axis_ns" and n == 4:
            return "drop"  # a drive that drops the move without saying why

    rig = DRig(hooks={"move": on_move})
    res, frames, events, row, _ = run(tmp_path, rig=rig)
    assert (res.status, exit_code(res), len(frames)) == ("aborted", 3, 3)
    assert row["reason"].startswith("device fault: axis_ns [move_to]: stopped at ")
    assert row["reason"].endswith("with no fault reported")


def test_homing_that_never_starts_is_a_device_fault(tmp_path):
    rig = DRig()
    rig.axes["ew"].home = lambda: None  # acknowledges, does nothing
    res, frames, events, row, _ = run(tmp_path, rig=rig)
    assert (res.status, exit_code(res), frames) == ("aborted", 3, [])
    assert row["reason"] == "device fault: axis_ew [home]: standing but not homed, with no fault reported"


def test_resume_refuses_when_the_plan_changed(tmp_path):
    def on_move(axis, n):
        if axis.name == "axis_ew" and n == 4:
            (tmp_path / "STOP").touch()

    res1, frames1, *_ = run(tmp_path, rig=DRig(hooks={"move": on_move}))
    (tmp_path / "STOP").unlink()
    with RunLog(tmp_path / "runlog.sqlite") as log:  # as if a planner change moved frame 2
        log._db.execute("UPDATE frames SET target_ew = target_ew + 1e-6 WHERE idx = 2")
    with pytest.raises(InputError, match=r"run 1 logged frame 2 \(repeat 0\) at a target today's plan "
                                         r"does not have; the plan changed, cannot resume"):
        run(tmp_path, resume=res1.run_id)


def test_device_error_stops_the_axes_before_touching_the_log(tmp_path):
    # the log failing as the fault is recorded (disk full, a locked file) must not leave the
    # motors running: both axes are stopped first (was: the fault event was written first,
    # its error escaped the handler and no axis was stopped)
    import sqlite3

    class FailingLog(RunLog):
        def event(self, run_id, kind, message="", t=None):
            if kind == "fault":
                raise sqlite3.OperationalError("database or disk is full")
            super().event(run_id, kind, message, t)

    def on_move(axis, n):
        if axis.name == "axis_ew" and n == 3:
            raise DeviceTimeout("axis_ew", "no answer after 3 tries", "move abs")

    rig = DRig(hooks={"move": on_move})
    with FailingLog(tmp_path / "runlog.sqlite") as log:
        # the device fault stays the run's first cause (exit 3); the storage fault is added to
        # the reason, and the run is still marked aborted (was: the error escaped the engine)
        res, frames, events, row, _ = run(tmp_path, rig=rig, log=log)
        assert log.frame_count(1) == 2
    assert rig.axes["ns"].stops == 1 and rig.axes["ew"].stops == 1
    assert (res.status, exit_code(res), row["status"]) == ("aborted", 3, "aborted")
    assert row["reason"].startswith("device fault: axis_ew [move abs]: no answer after 3 tries; "
                                    "then storage fault: ") and "disk is full" in row["reason"]
    assert res.reason == row["reason"] and len(frames) == 2
    assert "fault" not in [e["kind"] for e in events]


def test_stop_signals_are_ctrl_c_kill_hangup_and_quit():
    assert set(STOP_SIGNALS) == {signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_signal_right_after_the_run_is_created_aborts_it(tmp_path, monkeypatch, sig):
    """The window between creating the run in the log and the first move is covered too."""
    from bench.store.runlog import RunLog

    real = RunLog.start_run

    def start_then_signal(self, **kw):
        rid = real(self, **kw)
        os.kill(os.getpid(), sig)
        return rid

    monkeypatch.setattr(RunLog, "start_run", start_then_signal)
    rig = DRig()
    res, frames, events, row, _ = run(tmp_path, rig=rig)
    assert (res.status, exit_code(res), row["reason"]) == ("aborted", 130, f"stopped by {sig.name}")
    assert frames == [] and rig.axes["ew"].moves == 0


class _FullStream(io.StringIO):
    """A stream that fails like /dev/full after ``ok`` writes."""

    def __init__(self, ok: int):
        super().__init__()
        self.ok = ok

    def write(self, text):
        if self.ok <= 0:
            raise OSError(28, "No space left on device")
        self.ok -= 1
        return super().write(text)


@pytest.mark.parametrize("ok", [0, 3])
def test_a_progress_stream_that_fails_never_ends_the_run(tmp_path, ok):
    stream = _FullStream(ok)
    res, frames, events, row, _ = run(tmp_path, rig=DRig(),
                                      opt=EngineOptions(progress=stream, progress_every=1,
                                                        announce=stream.write))
    assert row["status"] == "completed" and len(frames) == 15
    lost = [e["message"] for e in events if e["kind"] == "warning"]
    # each display that could not take its writes is named in a warning of the log
    assert all("No space left on device" in m and m.endswith("; the run went on") for m in lost)
    assert sorted(m.split(" lost (")[0] for m in lost) == (
        ["progress display", "run announcement"] if ok == 0 else ["progress display"])


# -- storage faults: the log's disk full, an I/O error, read-only, gone ---------------------------

def _failing_log_frame(monkeypatch, at: int, error):
    """RunLog.log_frame raising ``error`` from its ``at``-th call on (1-based), as SQLite does
    when the disk is full or the file cannot be written; the calls before it are real."""
    real = RunLog.log_frame
    calls = []

    def log_frame(self, run_id, rec, samples=()):
        calls.append((rec["repeat"], rec["idx"]))
        if len(calls) >= at:
            raise error
        return real(self, run_id, rec, samples)

    monkeypatch.setattr(RunLog, "log_frame", log_frame)
    return calls


@pytest.mark.parametrize("message", ["disk I/O error", "database or disk is full",
                                     "attempt to write a readonly database",
                                     "unable to open database file"])
def test_a_storage_fault_logging_a_frame_stops_the_axes_and_aborts_with_exit_4(tmp_path, monkeypatch,
                                                                               message):
    import sqlite3

    _failing_log_frame(monkeypatch, 4, sqlite3.OperationalError(message))
    rig = DRig()
    res, frames, events, row, _ = run(tmp_path, rig=rig)
    assert rig.axes["ns"].stops == 1 and rig.axes["ew"].stops == 1
    assert (res.status, exit_code(res), row["status"]) == ("aborted", 4, "aborted")
    log = tmp_path / "runlog.sqlite"
    assert row["reason"] == f"storage fault: {log}: {message} (logging frame 3 repeat 0 of run 1)"
    assert res.reason == row["reason"] and "\n" not in row["reason"]
    assert len(frames) == 3 and [f["idx"] for f in frames] == [0, 1, 2]  # committed frames stay
    assert events[-1]["kind"] == "abort" and events[-1]["message"] == row["reason"]
    assert res.verdict.passed is False
    assert res.verdict.reasons[0] == f"run aborted: {row['reason']}"


def test_an_sqlite_error_that_is_not_a_storage_fault_still_fails_the_run(tmp_path, monkeypatch):
    # only full / I/O error / read-only / cannot open are storage faults: anything else from
    # the log is a bug, marked 'failed' and raised (axes stopped first)
    import sqlite3

    _failing_log_frame(monkeypatch, 2, sqlite3.OperationalError("no such table: frames"))
    rig = DRig()
    with pytest.raises(sqlite3.OperationalError, match="no such table"):
        run(tmp_path, rig=rig)
    assert rig.axes["ns"].stops == 1 and rig.axes["ew"].stops == 1
    with RunLog(tmp_path / "runlog.sqlite") as log:
        assert log.run(1)["status"] == "failed"


def test_a_log_that_cannot_even_be_marked_aborted_says_so_and_resume_finishes_the_run(
        tmp_path, monkeypatch, capsys):
    import sqlite3

    from bench.errors import StorageFault

    calls = _failing_log_frame(monkeypatch, 5, sqlite3.OperationalError("database or disk is full"))

    def full(real):
        def write(self, *a, **kw):
            if len(calls) < 5:
                return real(self, *a, **kw)
            raise StorageFault(self.path, "database or disk is full", "a write")
        return write

    with monkeypatch.context() as m:  # every write after the frame's fails: nothing fits
        for name in ("set_status", "event", "checkpoint"):
            m.setattr(RunLog, name, full(getattr(RunLog, name)))
        rig = DRig()
        path = scene_file(tmp_path)
        scene = load_scene(path)
        plan = make_plan(scene, rig.config)
        with RunLog(tmp_path / "runlog.sqlite") as log:
            eng = Engine(scene, plan, rig, log, scene_text=path.read_text(), rig_text="double",
                         options=EngineOptions(control_dir=tmp_path))
            res = eng.run()
    assert rig.axes["ns"].stops == 1 and rig.axes["ew"].stops == 1
    assert (res.status, exit_code(res), res.frames_logged) == ("aborted", 4, 4)
    err = capsys.readouterr().err
    line, = err.splitlines()  # no display: one line on stderr, no traceback
    assert line.startswith(f"run 1 aborted: storage fault: {tmp_path / 'runlog.sqlite'}: database "
                           f"or disk is full (logging frame 4 repeat 0 of run 1); the log could not "
                           f"be marked aborted either (")
    assert line.endswith(f"it still says running: once the log can be written, `bench scan {path} "
                         f"--out {tmp_path} --resume 1` finishes the run")
    assert res.reason in line
    with RunLog(tmp_path / "runlog.sqlite") as log:
        assert (log.run(1)["status"], log.frame_count(1)) == ("running", 4)  # the honest state
    monkeypatch.undo()  # space is back
    assert len(calls) == 5
    res2, frames2, events2, row2, plan = run(tmp_path, resume=1)
    assert (res2.status, exit_code(res2), row2["status"]) == ("completed", 0, "completed")
    assert [(f["repeat"], f["idx"]) for f in frames2] == [(fr.repeat, fr.index) for fr in plan.frames]
    assert events2[0]["message"].startswith("4 of 15 frames already logged; previous status running")


def test_a_storage_fault_closing_a_finished_run_aborts_it_with_exit_4(tmp_path, monkeypatch):
    # every frame logged, but the run cannot be marked completed: exit 4, never a pass; it is
    # marked aborted where the log still takes that, and --resume completes it measuring nothing
    from bench.errors import StorageFault

    real = RunLog.finish

    def finish(self, run_id, status, reason=None):
        if status == "completed":
            raise StorageFault(self.path, "disk I/O error", f"marking run {run_id} completed")
        return real(self, run_id, status, reason)

    monkeypatch.setattr(RunLog, "finish", finish)
    rig = DRig()
    res, frames, events, row, _ = run(tmp_path, rig=rig)
    assert (res.status, exit_code(res), row["status"], len(frames)) == ("aborted", 4, "aborted", 15)
    assert row["reason"] == (f"storage fault: {tmp_path / 'runlog.sqlite'}: disk I/O error "
                             f"(marking run 1 completed)")
    assert res.passed is False
    monkeypatch.undo()
    rig2 = DRig()
    res2, frames2, _, row2, _ = run(tmp_path, rig=rig2, resume=1)
    assert (exit_code(res2), row2["status"], len(frames2), rig2.axes["ns"].moves) == (0, "completed", 15, 0)


def test_a_log_that_cannot_be_read_back_gives_exit_4_and_no_summary(tmp_path, monkeypatch):
    import sqlite3

    def frames(self, run_id, columns=None):
        raise sqlite3.OperationalError("disk I/O error")

    rig = DRig()
    path = scene_file(tmp_path)
    scene = load_scene(path)
    plan = make_plan(scene, rig.config)
    with RunLog(tmp_path / "runlog.sqlite") as log:
        eng = Engine(scene, plan, rig, log, scene_text=path.read_text(), rig_text="double",
                     options=EngineOptions(control_dir=tmp_path))
        monkeypatch.setattr(RunLog, "frames", frames)
        res = eng.run()
        monkeypatch.undo()
        assert (log.run(1)["status"], log.frame_count(1)) == ("completed", 15)
    assert (res.status, exit_code(res), res.summary, res.frames_logged) == ("completed", 4, {}, 15)
    assert res.passed is False
    assert res.verdict.reasons == (f"no summary: the log cannot be read back (storage fault: "
                                   f"{tmp_path / 'runlog.sqlite'}: disk I/O error)",)
    assert res.line().startswith("run 1 completed: 15/15 frames, ? pointing error max n/a")


def test_a_log_that_turns_read_only_mid_run_is_a_storage_fault_from_sqlite_itself(tmp_path, capsys):
    # no monkeypatched write path: during frame 4 the log's connection is swapped for a
    # mode=ro one, so SQLite itself refuses the frame ("attempt to write a readonly database")
    # and every write after it, the abort mark included: the run stays 'running', said so
    import sqlite3

    db = tmp_path / "runlog.sqlite"
    log = RunLog(db)
    swapped = []

    def on_move(axis, n):
        if axis.name == "axis_ns" and n == 5 and not swapped:
            swapped.append(log._db)
            log._db = sqlite3.connect(f"file:{db}?mode=ro", uri=True, isolation_level=None)
            log._db.row_factory = sqlite3.Row

    rig = DRig(hooks={"move": on_move})
    try:
        path = scene_file(tmp_path)
        scene = load_scene(path)
        plan = make_plan(scene, rig.config)
        eng = Engine(scene, plan, rig, log, scene_text=path.read_text(), rig_text="double",
                     options=EngineOptions(control_dir=tmp_path))
        res = eng.run()
    finally:
        if swapped:
            log._db.close()
            log._db = swapped[0]
        log.close()
    assert swapped and rig.axes["ns"].stops == 1 and rig.axes["ew"].stops == 1
    assert (res.status, exit_code(res), res.frames_logged) == ("aborted", 4, 4)
    assert res.reason.startswith(f"storage fault: {db}: attempt to write a readonly database "
                                 f"(logging frame 4 repeat 0 of run 1); the log could not be marked "
                                 f"aborted either (")
    line, = capsys.readouterr().err.splitlines()
    assert line == f"run 1 aborted: {res.reason}"
    res2, frames2, _, row2, plan = run(tmp_path, resume=1)  # writable again: finished
    assert (exit_code(res2), row2["status"], len(frames2)) == (0, "completed", 15)
    assert len({(f["repeat"], f["idx"]) for f in frames2}) == 15


def test_a_stop_recorded_during_start_up_is_acted_on_before_the_rig_opens(tmp_path, monkeypatch):
    """A signal outside a running scan is recorded (bench.run.stop), never raised into the code it
    interrupts (it once broke the emulators' start-up half-way): run_scene checks the record
    before opening the rig, and nothing is opened or logged."""
    import bench.run.rig
    from bench.run import stop
    from bench.run.session import run_scene

    opened = []
    monkeypatch.setattr(bench.run.rig, "open_rig", lambda *a, **kw: opened.append(a))
    stop.request("SIGTERM")
    try:
        with pytest.raises(stop.Stopped, match="stopped by SIGTERM"):
            run_scene(scene_file(tmp_path), out_dir=tmp_path / "out")
    finally:
        stop.clear()
    assert opened == []
    with RunLog(tmp_path / "out" / "runlog.sqlite") as log:
        assert log.runs() == []
