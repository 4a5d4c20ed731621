"""A sweep's plan estimate against the simulated scan (issue 12: within 5 %), on every simulated
rig: the shipped sweep scene, the full disk swept, and generated boxes, through the same code."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from bench.run.session import run_scene
from bench.scene.config import load_rig, load_scene
from bench.scene.planner import make_plan

ROOT = Path(__file__).resolve().parents[2]
RIGS = ("sim", "sim-serial", "sim-can")
BOX = ('[mirror]\nmode = "{mode}"\n[region]\nkind = "box"\new_min_deg = {e0}\new_max_deg = {e1}\n'
       'ns_min_deg = {n0}\nns_max_deg = {n1}\n[frame]\new_deg = {f}\nns_deg = {f}\n'
       '[scan]\npattern = "sweep"\nrate_deg_s = {rate}\nsample_hz = 50\n'
       '[settle]\nkind = "{settle}"\n{settle_keys}')
CASES = {
    "box-planar-encoder": dict(mode="planar", e0=-3, e1=4, n0=-2, n1=3, f=1.0, rate=15,
                               settle="encoder", settle_keys="counts = 200\ntimeout_s = 0.5\n"),
    "box-y45-dwell": dict(mode="y45", e0=-2, e1=2, n0=1, n1=4, f=1.5, rate=10, settle="dwell",
                          settle_keys="dwell_s = 0.02\n"),
    "box-x45-dwell": dict(mode="x45", e0=-4, e1=1, n0=-3, n1=0, f=1.0, rate=20, settle="dwell",
                          settle_keys="dwell_s = 0.01\n"),
}


def _check(scene_path, rig, tmp_path, scene=None):
    rig_path = str(ROOT / "rigs" / f"{rig}.toml")
    sc = scene if scene is not None else load_scene(scene_path)
    est = make_plan(sc, load_rig(rig_path)).estimated_duration_s
    res = run_scene(scene_path, rig_path=rig_path, out_dir=tmp_path, scene=scene,
                    label=None if scene is None else "pattern=sweep")
    assert res.status == "completed", res.reason
    sim = res.summary["scan_time_s"]
    print(f"{Path(scene_path).stem} on {rig}: estimate {est:.3f} s, simulated {sim:.3f} s, "
          f"{100 * (est / sim - 1):+.2f} %")
    assert est == pytest.approx(sim, rel=0.05)


@pytest.mark.parametrize("rig", RIGS)
def test_the_shipped_sweep_scene_is_estimated_within_5_percent(rig, tmp_path):
    _check(ROOT / "scenes" / "sector_sweep.toml", rig, tmp_path)


@pytest.mark.parametrize("rig", RIGS)
def test_the_full_disk_swept_is_estimated_within_5_percent(rig, tmp_path):
    path = ROOT / "scenes" / "full_disk.toml"
    _check(path, rig, tmp_path, dataclasses.replace(load_scene(path), pattern="sweep"))


@pytest.mark.parametrize("rig", RIGS)
@pytest.mark.parametrize("case", sorted(CASES))
def test_generated_sweeps_are_estimated_within_5_percent(rig, case, tmp_path):
    p = tmp_path / f"{case}.toml"
    p.write_text(BOX.format(**CASES[case]))
    _check(p, rig, tmp_path / "out")
