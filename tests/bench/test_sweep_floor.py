"""The sweep benchmark's kinematic floor (benchmarks/sweep_bench.py ``sweep_floor``): each term
counted once, and below what the simulated sweep takes."""
from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest

from bench.run.session import run_scene
from bench.scene.config import load_rig, load_scene
from bench.scene.motion import move_time
from bench.scene.planner import make_plan

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
import sweep_bench  # noqa: E402

TWO_ROWS = ('[mirror]\nmode = "x45"\n[region]\nkind = "box"\new_min_deg = -1.5\new_max_deg = 1.5\n'
            'ns_min_deg = 1\nns_max_deg = 3\n[frame]\new_deg = 1\nns_deg = 1\noverlap = 0.1\n'
            '[scan]\npattern = "sweep"\n[settle]\nkind = "dwell"\ndwell_s = 0.01\n')


def rig_path(name: str) -> str:
    return str(ROOT / "rigs" / f"{name}.toml")


def test_the_floor_adds_each_term_once(tmp_path):
    scene = tmp_path / "two.toml"
    scene.write_text(TWO_ROWS)
    cfg = load_rig(rig_path("sim"))
    rows = make_plan(load_scene(scene), cfg).rows
    assert len(rows) >= 2 and all(a.direction != b.direction for a, b in zip(rows, rows[1:]))
    ns, ew = cfg.axes["ns"], cfg.axes["ew"]
    r0 = rows[0]
    want = max(float(move_time(r0.start[0], ns.max_speed, ns.accel)),     # from home
               float(move_time(r0.start[1], ew.max_speed, ew.accel)))
    want += r0.speed / ew.accel + rows[-1].speed / ew.accel              # first ramp, last
    want += sum(r.duration for r in rows)        # the default window: the whole row
    for a, b in zip(rows, rows[1:]):
        # x45: each line is one N/S angle, the step is between them
        step = float(move_time(b.beta_at_alpha(b.alpha0) - a.beta_at_alpha(a.alpha0),
                               ns.max_speed, ns.accel))
        want += max((a.speed + b.speed) / ew.accel, step)
    assert sweep_bench.sweep_floor(scene, rig_path("sim")) == pytest.approx(want, rel=1e-9)


@pytest.mark.parametrize("rig", ["sim", "sim-serial", "sim-can"])
def test_the_floor_is_below_the_simulated_sweep(tmp_path, rig):
    scene = ROOT / "scenes" / "sector.toml"
    swept = dataclasses.replace(load_scene(scene), pattern="sweep")
    res = run_scene(scene, rig_path=rig_path(rig), out_dir=tmp_path, scene=swept)
    assert res.status == "completed", res.reason
    t = res.summary["scan_time_s"]
    floor = sweep_bench.sweep_floor(scene, rig_path(rig))
    # a bound: below; and most of the scan is motion it counts (settles, bus, margins are not)
    assert 0.75 * t < floor < t


def test_the_floor_counts_space_looks_below_the_simulated_full_disk(tmp_path):
    scene = ROOT / "scenes" / "full_disk.toml"
    swept = dataclasses.replace(load_scene(scene), pattern="sweep")
    res = run_scene(scene, rig_path=rig_path("sim"), out_dir=tmp_path, scene=swept)
    assert res.status == "completed", res.reason
    t = res.summary["scan_time_s"]
    floor = sweep_bench.sweep_floor(scene, rig_path("sim"))
    assert 0.75 * t < floor < t
