"""Continuous sweeps run on the simulated rigs (bench.run.flyscan): the E/W axis cruises at the
row's rate while the encoders are sampled, each frame is a window of its row, every frame is
logged once across a stop and a resume, a pause waits for the row's end, a stop decelerates
at once."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.run import events as ev
from bench.run.control import Control
from bench.run.session import run_scene
from bench.scene import sweep
from bench.scene.config import load_rig, load_scene
from bench.scene.planner import make_plan
from bench.store.runlog import RunLog

ROOT = Path(__file__).resolve().parents[2]
RIGS = ["sim", "sim-serial", "sim-can"]   # Modbus TCP, Zaber + RTU, CANopen
SMALL = ('[mirror]\nmode = "planar"\n[region]\nkind = "box"\new_min_deg = -2\new_max_deg = 2\n'
         'ns_min_deg = 1\nns_max_deg = 4\n[frame]\new_deg = 1\nns_deg = 1\n'
         '[scan]\npattern = "sweep"\nrate_deg_s = 15\nsample_hz = 50\n'
         '[settle]\nkind = "dwell"\ndwell_s = 0.01\n')


def small_scene(tmp_path) -> Path:
    p = tmp_path / "small.toml"
    p.write_text(SMALL)
    return p


def rig_path(name: str) -> str:
    return str(ROOT / "rigs" / f"{name}.toml")


@pytest.mark.parametrize("rig", RIGS)
def test_a_sweep_cruises_each_row_at_its_rate_and_logs_every_frame_once(tmp_path, rig):
    scene = small_scene(tmp_path)
    plan = make_plan(load_scene(scene), load_rig(rig_path(rig)))
    rows = plan.rows
    res = run_scene(scene, rig_path=rig_path(rig), out_dir=tmp_path / "out")
    assert res.status == "completed", res.reason
    with RunLog(tmp_path / "out" / "runlog.sqlite") as log:
        frames = log.frames(res.run_id)
        streams = log.sweep_rows(res.run_id)
    assert sorted((f["repeat"], f["idx"]) for f in frames) == \
        sorted((f.repeat, f.index) for f in plan.frames)
    assert [(s["repeat"], s["row"]) for s in streams] == [(r.repeat, r.row) for r in rows]
    cfg = load_rig(rig_path(rig))
    cps = cfg.encoders["ew"].counts_per_rad / cfg.axes["ew"].steps_per_rad   # counts per step
    for r, s in zip(rows, streams):
        t, _cn, ce, t_ns = s["enc"]
        assert np.all(np.diff(t_ns) > 0)
        assert np.all(np.diff(t) > 0)
        # inside the row the E/W encoder runs at the row's speed (the drive's, 1 %)
        inside = (t > s["t_row0"] + 0.01) & (t < s["t_row0"] + r.duration - 0.01)
        assert inside.sum() >= 3
        slope = np.polyfit(t[inside], ce[inside], 1)[0]
        assert abs(slope) == pytest.approx(r.speed * cps, rel=0.01)
        # samples at sample_hz
        assert np.median(np.diff(t)) == pytest.approx(1 / 50, rel=0.05)
    for f in frames:
        for key in ("enc_cross_urad", "enc_along_urad", "enc_smear_urad", "enc_err_urad"):
            assert f[key] is not None and np.isfinite(f[key])
        # the window [t_moved, t_read]; frames that overlap have windows that overlap, so
        # only the frame time (from the last window's close) is ordered
        assert f["t_moved"] < f["t_read"] and f["t_start"] < f["t_read"]
        assert f["settle_s"] == pytest.approx(1.0 / 15.0)     # the default window
    # the frame times add up to the scan, turnarounds and run-downs included
    times = sorted(frames, key=lambda f: f["t_start"])
    for a, b in zip(times, times[1:]):
        assert b["t_start"] == pytest.approx(a["t_read"], abs=1e-9)
    assert res.summary["scan_time_s"] == pytest.approx(times[-1]["t_read"] - times[0]["t_start"])
    for key in ("cross_scan_urad", "along_scan_urad", "smear_urad"):
        assert res.summary[key]["n"] == len(frames)


class _StopIn(ev.Display):
    """Stops (or pauses) the run through its control once ``after`` rows have been logged,
    then at the ``ticks``-th sample of the next row (the engine asks at every tick)."""

    def __init__(self, control: Control, after: int, action: str):
        super().__init__()
        self.control, self.after, self.action, self.rows = control, after, action, 0
        self.paused_after_rows: int | None = None

    def __call__(self, event):
        if isinstance(event, ev.RowSwept):
            self.rows += 1
        if isinstance(event, ev.Paused) and self.paused_after_rows is None:
            self.paused_after_rows = self.rows
            self.control.resume("test")


def _run_with(tmp_path, rig, action, after=1):
    scene = small_scene(tmp_path)
    control = Control(None)
    watcher = _StopIn(control, after, action)
    from bench.run import flyscan

    real = flyscan.SweepCycle._sweep_row

    def row_then_act(self, row, frames, t_prev, next_start=None):
        if watcher.rows == after and not getattr(watcher, "acted", False):
            watcher.acted = True
            # asked during the row: the engine takes it at its next sample tick
            (control.stop("stopped by the test") if action == "stop" else control.pause("test"))
        return real(self, row, frames, t_prev, next_start)

    flyscan.SweepCycle._sweep_row = row_then_act
    try:
        res = run_scene(scene, rig_path=rig_path(rig), out_dir=tmp_path / "out",
                        displays=[watcher], control=control)
    finally:
        flyscan.SweepCycle._sweep_row = real
    return scene, res, watcher


@pytest.mark.parametrize("rig", RIGS)
def test_a_stop_in_a_row_aborts_and_a_resume_resweeps_that_row_logging_each_frame_once(tmp_path, rig):
    scene, res, watcher = _run_with(tmp_path, rig, "stop", after=1)
    assert res.status == "aborted" and "stopped by the test" in res.reason
    plan = make_plan(load_scene(scene), load_rig(rig_path(rig)))
    rows = plan.rows
    with RunLog(tmp_path / "out" / "runlog.sqlite") as log:
        logged = {(f["repeat"], f["idx"]) for f in log.frames(res.run_id)}
        assert [s["row"] for s in log.sweep_rows(res.run_id)] == [rows[0].row]
    # the first row's frames only: the row in flight logged none of its frames
    assert logged == {(plan.frames[i].repeat, plan.frames[i].index) for i in rows[0].frames}
    res2 = run_scene(scene, rig_path=rig_path(rig), out_dir=tmp_path / "out", resume=res.run_id)
    assert res2.status == "completed", res2.reason
    with RunLog(tmp_path / "out" / "runlog.sqlite") as log:
        keys = [(f["repeat"], f["idx"]) for f in log.frames(res.run_id)]
        streams = log.sweep_rows(res.run_id, last_pass=False)
    assert len(keys) == len(set(keys)) == len(plan.frames)
    assert [s["row"] for s in streams] == [r.row for r in rows]   # each row swept once to its end


@pytest.mark.parametrize("rig", RIGS)
def test_a_pause_in_a_row_takes_effect_at_its_end(tmp_path, rig):
    scene, res, watcher = _run_with(tmp_path, rig, "pause", after=1)
    assert res.status == "completed", res.reason
    # asked during the second row: paused once that row was logged, not inside it
    assert watcher.paused_after_rows == 2


def test_a_stop_decelerates_the_axes_at_once(tmp_path, monkeypatch):
    # asked as the second row begins: the engine stops the axes at its next sample tick,
    # with the E/W axis short of its run-down end, not after the row
    from bench.run.engine import Engine
    from drivers.base import axis_statuses

    seen = {}
    real = Engine._stop_all

    def stop_all(self):
        seen["t"] = self._now()
        real(self)
        seen["standing"] = axis_statuses(self.axes)

    monkeypatch.setattr(Engine, "_stop_all", stop_all)
    scene, res, _ = _run_with(tmp_path, "sim-serial", "stop", after=1)
    assert res.status == "aborted"
    plan = make_plan(load_scene(scene), load_rig(rig_path("sim-serial")))
    r = plan.rows[1]
    with RunLog(tmp_path / "out" / "runlog.sqlite") as log:
        first = log.sweep_rows(res.run_id)[0]
        t_row1_end = max(f["t_read"] for f in log.frames(res.run_id))
    # the stop came within the second row's run-up (plus its settle), not at its end
    assert seen["t"] - t_row1_end < r.lead_s + 0.1
    ew = seen["standing"][1].position
    lo, hi = sorted((r.start[1], r.end_ew))
    assert lo <= ew <= hi and abs(ew - r.end_ew) > 0.25 * abs(r.end_ew - r.start[1])
    assert first["row"] == plan.rows[0].row


def test_the_sweep_streams_are_small_in_the_log(tmp_path):
    res = run_scene(small_scene(tmp_path), rig_path=rig_path("sim-serial"), out_dir=tmp_path / "o")
    with RunLog(tmp_path / "o" / "runlog.sqlite") as log:
        rows = log._conn.execute("SELECT n_enc, length(enc) FROM sweep_rows WHERE run_id = ?",
                                 (res.run_id,)).fetchall()
    assert rows and all(size == 32 * n for n, size in rows)   # 4 float64 a sample, no more


def test_sweep_defaults_are_the_documented_ones(tmp_path):
    p = tmp_path / "bare.toml"
    p.write_text('[region]\nkind = "box"\new_min_deg = -2\new_max_deg = 2\nns_min_deg = -1\n'
                 'ns_max_deg = 1\n[frame]\new_deg = 1\nns_deg = 1\n[scan]\npattern = "sweep"\n')
    sc = load_scene(p)
    plan = make_plan(sc, load_rig(None))
    assert sc.rate is None and sc.sample_hz == 50.0 and sc.integration_s is None
    rate = sweep.scene_rate(plan)
    assert sweep.integration_s(plan, rate) == pytest.approx(sc.frame_ew / rate)


def test_a_drive_with_coarse_speed_units_runs_its_rows_at_its_own_rate_and_says_so(tmp_path):
    # the default rig's Leadshine drives set a move's speed in whole rpm (213.3 steps/s): the
    # row runs at the rate that speed gives, its windows follow it, and the run says so
    from drivers.modbus.devices import ModbusAxis

    scene = small_scene(tmp_path)
    cfg = load_rig(rig_path("sim"))
    plan = make_plan(load_scene(scene), cfg)
    res = run_scene(scene, rig_path=rig_path("sim"), out_dir=tmp_path / "out")
    assert res.status == "completed", res.reason
    with RunLog(tmp_path / "out" / "runlog.sqlite") as log:
        warn = [e["message"] for e in log.events(res.run_id, "warning")]
        streams = log.sweep_rows(res.run_id)
    assert len(warn) == 1 and "off the rate asked" in warn[0] and "its speed resolution" in warn[0]
    params = dict(cfg.axes["ew"].params)
    for r, s in zip(plan.rows, streams):
        q = ModbusAxis.speed_for(params, r.speed, name="axis.ew")
        assert q != r.speed
        assert s["rate"] == pytest.approx(r.rate * q / r.speed, rel=1e-12)
    # the along-scan error is the mirror's against the line the drive runs, not the rounding
    # (0.2 % of a row: 100-300 µrad at its end); the encoders' track, whose crossing of the
    # row's start is the trigger
    with RunLog(tmp_path / "out" / "runlog.sqlite") as log:
        along = [abs(f["enc_along_urad"]) for f in log.frames(res.run_id)]
    assert max(along) < 10.0


@pytest.mark.parametrize("rig", ["sim", "sim-can"])
def test_the_streamed_n_s_holds_the_line_without_a_standing_lag(tmp_path, rig):
    # planar rows at 5 deg/s: the N/S is streamed along each line by a PI loop. A proportional
    # loop alone kept some 40 counts of lag (the gears' backlash, the drive's speed), and the
    # truth sensor's cross-scan RMS read 42 (sim) and 36 (sim-can) µrad; on these rigs the
    # hidden misalignments add little to it (on sim-serial they are most of it: not judged
    # here)
    import dataclasses
    import math

    scene_path = ROOT / "scenes" / "sector_sweep.toml"
    scene = dataclasses.replace(load_scene(scene_path), rate=math.radians(5.0))
    res = run_scene(scene_path, rig_path=rig_path(rig), out_dir=tmp_path, scene=scene)
    assert res.status == "completed", res.reason
    with RunLog(tmp_path / "runlog.sqlite") as log:
        cross = np.array([f["truth_cross_urad"] for f in log.frames(res.run_id)], dtype=float)
    assert cross.size == 19 and np.all(np.isfinite(cross))
    assert math.sqrt(float(np.mean(cross ** 2))) < 25.0
