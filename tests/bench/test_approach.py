"""Unidirectional (anti-backlash) approach, ``[scan] approach``: on the default simulated rig the
gear backlash no longer splits the encoder-minus-commanded angle by arrival side, a calibration
fitted and used with the same approach points to a few µrad, the plan's duration counts the
overshoot legs and the soft-limit check covers the overshoot points."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bench.cli import main
from bench.scene.config import DEFAULT_RIG, load_rig, load_scene
from bench.errors import InputError
from bench.scene.motion import move_time, overshoot_steps
from bench.scene.planner import make_plan
from bench.store.runlog import RunLog
from fakes.plant import AxisConfig, HiddenErrors

ROOT = Path(__file__).resolve().parents[2]
GRID = ROOT / "scenes" / "calibration_grid.toml"
HALF_BAND = 0.5 * AxisConfig().backlash_rad * 1e6   # µrad: the shaft lags the gear by this

# 5 x 3 points, two passes (the second backwards): both axes arrive from both sides
SPREAD = """name = "spread"
[mirror]
mode = "planar"
[region]
kind = "grid"
ew_min_deg = -8.0
ew_max_deg = 8.0
ns_min_deg = -6.0
ns_max_deg = 6.0
points_ew = 5
points_ns = 3
[frame]
ew_deg = 2.0
ns_deg = 2.0
[scan]
repeats = 2
{scan}
[settle]
kind = "encoder"
counts = 10
dwell_s = 0.01
timeout_s = 1.0
"""

# the calibration test's box (tests/bench/test_calibrate.py): 80 frames
BOX = """name = "box"
[mirror]
{mirror}
[region]
kind = "box"
ew_min_deg = -8.0
ew_max_deg = 8.0
ns_min_deg = -7.0
ns_max_deg = 7.0
[frame]
ew_deg = 2.0
ns_deg = 2.0
[scan]
{scan}
[settle]
kind = "encoder"
counts = 10
dwell_s = 0.01
timeout_s = 1.0
"""


def approach(name: str) -> str:
    return "" if name == "direct" else f'approach = "{name}"'


def arrival_sides(steps: np.ndarray) -> np.ndarray:
    """Sign of the last non-zero frame-to-frame move (from home, step 0) per frame: the side a
    direct approach arrives from."""
    d = np.diff(np.concatenate([[0], steps]))
    idx = np.maximum.accumulate(np.where(d != 0, np.arange(len(d)), 0))
    return np.sign(d[idx])


def planned_approach_moves(steps_ns, steps_ew, sign: int) -> int:
    """Frames where an axis moves against ``sign`` (or the first frame stands still after homing)."""
    d = np.diff(np.concatenate([[[0, 0]], np.column_stack([steps_ns, steps_ew])]), axis=0)
    need = (d * sign < 0)
    need[0] |= d[0] == 0
    return int(need.any(axis=1).sum())


def _rms(v) -> float:
    v = np.asarray(v, dtype=float)
    return float(np.sqrt(np.mean(v * v)))


# -- the spread collapses --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def spread_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("spread")
    runs = {}
    for rid, name in enumerate(("direct", "positive", "negative"), start=1):
        p = out / f"{name}.toml"
        p.write_text(SPREAD.format(scan=approach(name)))
        assert main(["scan", str(p), "--out", str(out)]) == 0
        with RunLog(out / "runlog.sqlite") as log:
            runs[name] = log.frames(rid)
    return out, runs


def test_encoder_minus_commanded_no_longer_splits_by_arrival_side(spread_runs, capsys):
    _, runs = spread_runs
    h = HiddenErrors.draw(DEFAULT_RIG["seed"])
    # encoder minus commanded = home-switch zero + encoder zero -/+ half the dead band
    offset = {"ns": (h.ns_zero + h.ns_encoder_zero) * 1e6, "ew": (h.ew_zero + h.ew_encoder_zero) * 1e6}
    seen = {}
    for name, frames in runs.items():
        assert len(frames) == 30
        for axis, enc, cmd in (("ns", "enc_beta", "cmd_beta"), ("ew", "enc_alpha", "cmd_alpha")):
            diff = np.array([(f[enc] - f[cmd]) * 1e6 for f in frames])
            side = arrival_sides(np.array([f[f"cmd_steps_{axis}"] for f in frames]))
            plus, minus = diff[side > 0], diff[side < 0]
            assert len(plus) >= 10 and len(minus) >= 10   # both sides, in every run
            seen[name, axis] = (float(plus.mean()), float(minus.mean()), float(diff.std()))
    for axis in ("ns", "ew"):
        p, m, std = seen["direct", axis]
        # direct: the two arrival sides sit a dead band (20 µrad) apart, measured 18.4 / 20.3
        assert 15.0 < m - p < 23.0, seen
        assert p == pytest.approx(offset[axis] - HALF_BAND, abs=2.0)
        assert std > 8.0
        for name, lag in (("positive", -HALF_BAND), ("negative", HALF_BAND)):
            p, m, std = seen[name, axis]
            # one side only: the split is gone (measured < 0.7 µrad) and the spread is the
            # encoder noise and resonance (std 0.84..0.91 µrad, from 9.3 / 10.2 direct)
            assert abs(p - m) < 1.5, seen
            assert std < 1.5 and seen["direct", axis][2] / std > 7.0, seen
            assert (p + m) / 2 == pytest.approx(offset[axis] + lag, abs=1.5), seen


def test_approach_moves_counted_as_planned(spread_runs):
    out, runs = spread_runs
    rig = load_rig(None)
    for name, sign in (("positive", 1), ("negative", -1)):
        frames = runs[name]
        want = planned_approach_moves([f["cmd_steps_ns"] for f in frames],
                                      [f["cmd_steps_ew"] for f in frames], sign)
        plan = make_plan(load_scene(out / f"{name}.toml"), rig)
        assert plan.approach_moves == want and plan.to_dict()["approach_moves"] == want
        assert 10 <= want < 30
    direct = make_plan(load_scene(out / "direct.toml"), rig)
    assert direct.approach_moves == 0 and direct.to_dict()["approach"] == "direct"


def test_run_summary_counts_approach_moves(tmp_path, capsys):
    from bench.run.session import run_scene

    p = tmp_path / "spread.toml"
    p.write_text(SPREAD.format(scan=approach("positive")))
    res = run_scene(p, out_dir=tmp_path)
    with RunLog(tmp_path / "runlog.sqlite") as log:
        fr = log.frames(res.run_id)
    want = planned_approach_moves([f["cmd_steps_ns"] for f in fr], [f["cmd_steps_ew"] for f in fr], 1)
    assert res.summary["approach_moves"] == want
    # the direct approach keeps the summary it always had
    q = tmp_path / "direct.toml"
    q.write_text(SPREAD.format(scan=""))
    assert "approach_moves" not in run_scene(q, out_dir=tmp_path).summary


# -- end to end: calibrate and scan with the same approach ----------------------------------------

def _grid_with(name: str) -> str:
    text = GRID.read_text(encoding="utf-8")
    return text if name == "direct" else text.replace("[scan]\n", f"[scan]\n{approach(name)}\n")


def test_calibrated_scan_with_positive_approach(tmp_path, capsys):
    out = tmp_path / "runs"
    db = out / "runlog.sqlite"
    rms = {}
    for rid, name in ((1, "direct"), (3, "positive")):  # grid rid, its box rid + 1
        grid = tmp_path / f"grid_{name}.toml"
        grid.write_text(_grid_with(name))
        assert main(["scan", str(grid), "--out", str(out)]) == 0
        cal = tmp_path / f"cal_{name}.toml"
        assert main(["calibrate", str(rid), "--log", str(db), "--out", str(cal)]) == 0
        box = tmp_path / f"box_{name}.toml"
        box.write_text(BOX.format(mirror=f'calibration = "cal_{name}.toml"', scan=approach(name)))
        assert main(["scan", str(box), "--out", str(out)]) in (0, 1)
        with RunLog(db) as log:
            frames = log.frames(rid + 1)
            planned = log.run(rid + 1)["planned_frames"]
        assert len(frames) == planned == 80
        rms[name] = frames
    direct = _rms([f["truth_err_urad"] for f in rms["direct"]])
    positive = _rms([f["truth_err_urad"] for f in rms["positive"]])
    # measured 24.52 -> 4.61 µrad RMS (max 33.2 -> 10.09). The max was 7.3-7.7 while the
    # encoder and truth reads were simultaneous; since the fakes charge the wire, the
    # default rig's Modbus TCP latency (1 ms a transaction, half each way) puts the encoder
    # samples 0.5 ms (ew) and 1.5 ms (ns) before the truth sample, while the mirror still
    # rings inside the settle window (10 counts = 3.7 µrad mechanical): the calibration
    # grid's fit carries that motion (fitted model on encoder angles: 4.1 µrad RMS, max 9.7,
    # on the positive grid, whose short way back rings the mirror just before it arrives).
    # With the four links' latency_s set to 0 the same test measures 4.09 RMS, max 7.32.
    assert direct > 15.0
    assert positive < 6.0 and positive < direct / 4
    assert max(f["truth_err_urad"] for f in rms["positive"]) < 12.0
    # what is left is mostly the step quantisation (1 microstep = 4.9 µrad mechanical): the
    # calibrated model at the commanded whole steps misses the targets by 3.2 µrad RMS
    from bench.scene.config import load_calibration

    m = load_calibration(tmp_path / "cal_positive.toml").mirror
    fr = rms["positive"]
    f = m.forward(np.array([x["cmd_beta"] for x in fr]), np.array([x["cmd_alpha"] for x in fr]))
    quant = np.hypot(np.asarray(f.ew) - [x["target_ew"] for x in fr],
                     np.asarray(f.ns) - [x["target_ns"] for x in fr]) * 1e6
    assert 2.5 < _rms(quant) < 4.0
    # encoder noise, resonance, fit: 3.71 measured since the encoder settle samples at a fixed
    # rate and so ends earlier, on a mirror that still moves faster (test_calibrate says how much)
    assert math.sqrt(positive ** 2 - _rms(quant) ** 2) < 4.0


# -- plan: duration and soft limits ----------------------------------------------------------------

def test_plan_duration_counts_the_overshoot_legs(tmp_path):
    rig = load_rig(None)
    plans = {}
    for name in ("direct", "positive"):
        p = tmp_path / f"{name}.toml"
        p.write_text(SPREAD.format(scan=approach(name)))
        plans[name] = make_plan(load_scene(p), rig)
    ov = overshoot_steps(plans["positive"].scene, rig)
    assert ov == (18, 18)   # 0.005 deg = 87.3 µrad = 17.8 steps, rounded up
    n = plans["positive"].approach_moves
    back = float(move_time(18, 40_000.0, 400_000.0))  # the short way back: 13.4 ms
    assert back == pytest.approx(2 * math.sqrt(18 / 400_000.0))
    grow = plans["positive"].slew_s - plans["direct"].slew_s
    # each approach frame: the way back, plus the 18 steps further on the way out, plus up to
    # one status poll (2 ms) for each of the two legs
    assert n * back < grow < n * (back + 2 * 2e-3), (grow, n)
    settle_grow = plans["positive"].settle_s - plans["direct"].settle_s
    # the bus (fewer-txn's estimate counts it): each overshoot leg is two more move commands
    # and one more status poll (Modbus TCP: 1 ms latency each, 4 ms a leg), and each extra
    # settle sample one more encoder read (enc_s beside its sample_s)
    from bench.run.engine import EngineOptions
    from bench.scene.buscost import BusCost

    cost = BusCost(rig)
    leg = sum(cost.move_commands((0, 0))) + cost.status_poll((0, 0))
    assert leg == pytest.approx(4e-3)
    bus_grow = plans["positive"].bus_s - plans["direct"].bus_s
    assert bus_grow == pytest.approx(n * leg, rel=1e-9)
    # the extra settle samples' reads are the settle's own (settle_bus_s, inside settle_s), one
    # encoder read per sample, samples max(sample_s, read) apart
    enc_s = cost.encoder_read()
    period = max(EngineOptions().sample_s, enc_s)
    sb_grow = plans["positive"].estimate.settle_bus_s - plans["direct"].estimate.settle_bus_s
    assert sb_grow == pytest.approx(settle_grow * enc_s / period, rel=1e-6)
    assert plans["positive"].estimated_duration_s - plans["direct"].estimated_duration_s == \
        pytest.approx(grow + settle_grow + bus_grow, abs=1e-12)
    # the short way back rings the mirror up just before it arrives: longer encoder settles
    assert settle_grow > 0


def _rig_with_ns_low_limit(tmp_path, low_deg: float) -> Path:
    text = (ROOT / "rigs" / "sim.toml").read_text(encoding="utf-8")
    old = "soft_limits_deg = [-15.0, 15.0]   # mechanical angle"
    assert old in text
    p = tmp_path / "tight.toml"
    p.write_text(text.replace(old, f"soft_limits_deg = [{low_deg!r}, 15.0]", 1))
    return p


POINT = """name = "stare"
[region]
kind = "point"
ew_deg = 3.0
ns_deg = -4.5
[frame]
ew_deg = 2.0
ns_deg = 2.0
[scan]
repeats = 3
{scan}
"""


def test_soft_limit_check_catches_an_overshoot_beyond_a_limit(tmp_path, capsys):
    direct = tmp_path / "direct.toml"
    direct.write_text(POINT.format(scan=""))
    plan = make_plan(load_scene(direct), load_rig(None))
    beta = math.degrees(plan.frames[0].beta)
    # the low limit 0.002 deg under the target: the target is inside, the overshoot
    # (0.005 deg under it, positive approach) is not
    rig = _rig_with_ns_low_limit(tmp_path, round(beta - 0.002, 6))
    assert main(["plan", str(direct), "--rig", str(rig)]) == 0
    capsys.readouterr()
    pos = tmp_path / "positive.toml"
    pos.write_text(POINT.format(scan=approach("positive")))
    for cmd in ("plan", "scan"):
        args = [cmd, str(pos), "--rig", str(rig)] + (["--out", str(tmp_path / "runs")] if cmd == "scan" else [])
        assert main(args) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err, err
        assert err.startswith(f"bench: {rig}:axes.ns.soft_limits_deg: frame 0 (target ew 3.0000 deg, ns "
                              f"-4.5000 deg): its positive approach overshoots the ns axis to beta = "), err
        assert f"({pos}:scan.approach_overshoot_deg = 0.005), beyond its soft limits" in err
    assert not (tmp_path / "runs" / "runlog.sqlite").exists()  # refused before the log opens
    # a negative approach overshoots upwards: inside the limits
    neg = tmp_path / "negative.toml"
    neg.write_text(POINT.format(scan=approach("negative")))
    assert main(["plan", str(neg), "--rig", str(rig)]) == 0


# -- scene keys ------------------------------------------------------------------------------------

@pytest.mark.parametrize("scan,where,needle", [
    ('approach = "postive"', "scan.approach",
     "must be one of 'direct', 'positive', 'negative', got 'postive'; did you mean 'positive'?"),
    ('approach = "positive"\napproach_overshoot_deg = 0.0', "scan.approach_overshoot_deg",
     "must be in (0, 0.5], got 0"),
    ('approach = "negative"\napproach_overshoot_deg = 2.0', "scan.approach_overshoot_deg",
     "must be in (0, 0.5], got 2"),
    ('approach_overshoot_deg = 0.01', "scan.approach_overshoot_deg",
     'has no effect with approach = "direct"; set approach = "positive" or "negative"'),
    ('approach = 1', "scan.approach", "must be a string, got 1"),
])
def test_bad_approach_keys_name_file_and_key(tmp_path, scan, where, needle):
    p = tmp_path / "s.toml"
    p.write_text(POINT.format(scan=scan))
    with pytest.raises(InputError) as ei:
        load_scene(p)
    assert ei.value.where == f"{p}:{where}"
    assert ei.value.message == needle


def test_approach_keys_parsed():
    # defaults: the direct approach (as before), 0.005 deg when an approach is set
    s = load_scene(GRID)
    assert s.approach == "direct" and s.approach_overshoot == pytest.approx(math.radians(0.005))
