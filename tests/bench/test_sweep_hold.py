"""A sweep whose N/S drive takes no move speed: the N/S axis stands through each row (at the
middle of the β the line needs), the plan and the run say so with each row's curve, and the
cross-scan error, measured against the straight line, shows the curve; an E/W drive without
a speed steps the rows, and the warning names the driver's reason."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.cli import main
from bench.run.session import run_scene
from bench.scene.config import load_rig, load_scene
from bench.scene.planner import make_plan
from bench.store.runlog import RunLog
from drivers.errors import UnsupportedCommand
from drivers.modbus.devices import ModbusAxis

ROOT = Path(__file__).resolve().parents[2]
SCENE = ROOT / "scenes" / "sector_sweep.toml"
RIG = ROOT / "rigs" / "sim.toml"
WHY = "this lab profile writes a fixed speed in move_to's frame"


@pytest.fixture
def ns_without_speed(monkeypatch):
    """The default simulated rig, its N/S drive refusing a move speed as a profile without
    [speed] does (the simulated bench emulates the shipped profiles only)."""
    speed_for = ModbusAxis.speed_for.__func__

    def refuse(cls, cfg, speed, *, name):
        if name in ("axes.ns", "axis.ns"):
            raise UnsupportedCommand(name, f"cannot move at a set speed: {WHY}", "move_to speed")
        return speed_for(cls, cfg, speed, name=name)

    monkeypatch.setattr(ModbusAxis, "speed_for", classmethod(refuse))


def test_the_plan_holds_the_ns_axis_and_reports_each_rows_curve(ns_without_speed, capsys):
    plan = make_plan(load_scene(SCENE), load_rig(RIG))
    rows = plan.rows
    assert rows and all(r.held_drift is not None and not r.streams_ns for r in rows)
    for r in rows:
        assert np.ptp(r.path_beta) == 0.0 and r.start[0] == int(round(r.path_beta[0]))
        # planar rows at 4-6.5° N/S over 4-5° of E/W: the curve departs by about a millirad
        assert 5e-4 < r.held_drift < 4e-3, r.held_drift
    assert main(["plan", str(SCENE), "--rig", str(RIG)]) == 0
    out = capsys.readouterr().out
    assert f"sweep: warning: the N/S axis cannot be streamed (cannot move at a set speed: {WHY})" in out
    worst = max(r.held_drift for r in rows)
    assert f"up to {worst * 1e6:.0f} µrad of N/S departure from the line" in out
    assert out.count("N/S held: the curve departs up to") == len(rows)


def test_a_held_sweep_stands_the_ns_axis_and_measures_the_curve(ns_without_speed, tmp_path):
    plan = make_plan(load_scene(SCENE), load_rig(RIG))
    res = run_scene(SCENE, rig_path=str(RIG), out_dir=tmp_path / "out")
    assert res.status == "completed", res.reason
    with RunLog(tmp_path / "out" / "runlog.sqlite") as log:
        warn = [e["message"] for e in log.events(res.run_id, "warning")]
        streams = log.sweep_rows(res.run_id)
        frames = log.frames(res.run_id)
    assert any("the N/S axis cannot be streamed" in w for w in warn), warn
    assert len(frames) == len(plan.frames)
    for r, s in zip(plan.rows, streams):
        t, cn, _ce, t_ns = s["enc"]
        inside = (t_ns > s["t_row0"]) & (t_ns < s["t_row0"] + r.duration)
        assert inside.sum() >= 3
        # the N/S axis stands through the row (its encoder within noise and ringing: 20 µrad)
        assert np.ptp(cn[inside]) < 20e-6 * load_rig(RIG).encoders["ns"].counts_per_rad
    # against the straight line, the cross-scan error is the curve's departure (less what the
    # ends of the row, outside the windows, would add; plus the pointing errors of the rig)
    cross = max(abs(f["truth_cross_urad"]) for f in frames)
    worst = max(r.held_drift for r in plan.rows) * 1e6
    print(f"cross-scan max {cross:.0f} µrad, curve {worst:.0f} µrad")
    assert 0.5 * worst < cross < worst + 300.0, (cross, worst)
