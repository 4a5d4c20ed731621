"""A sweep's flying turnaround (bench.scene.sweep.turnaround, bench.run.flyscan): the next row
starts when the slower of its two paths allows, the E/W reversal or the N/S step and the
settle rule's hold, and a start the N/S was not settled for is flagged."""
from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from types import SimpleNamespace

import pytest

from bench.run.engine import EngineOptions
from bench.run.session import run_scene
from bench.scene import sweep
from bench.scene.buscost import BusCost
from bench.scene.config import load_rig, load_scene
from bench.scene.motion import move_time
from bench.scene.planner import make_plan
from bench.store.runlog import RunLog

ROOT = Path(__file__).resolve().parents[2]
RIGS = ["sim", "sim-serial", "sim-can"]
BOX = ('[mirror]\nmode = "{mode}"\n[region]\nkind = "box"\new_min_deg = -1.5\new_max_deg = 1.5\n'
       'ns_min_deg = 1\nns_max_deg = 8\n[frame]\new_deg = 1\nns_deg = {ns}\noverlap = 0.1\n'
       '[scan]\npattern = "sweep"\n'
       '[settle]\nkind = "encoder"\ncounts = 20\ndwell_s = 0.005\ntimeout_s = 0.5\n')


def box(tmp_path, mode: str, ns: float) -> Path:
    p = tmp_path / f"box_{mode}.toml"
    p.write_text(BOX.format(mode=mode, ns=ns))
    return p


def rig_path(name: str) -> str:
    return str(ROOT / "rigs" / f"{name}.toml")


def test_the_hold_is_what_the_settle_rule_needs_of_the_samples():
    p = 0.02
    enc = SimpleNamespace(kind="encoder", dwell_s=0.005, counts=20)
    # three stable samples, the first within a period of the step's end, and 1.5 periods
    # for the ringing; the dwell overlaps the samples
    assert sweep.flying_hold(enc, 3, p) == pytest.approx(3 * p + 1.5 * p)
    assert sweep.flying_hold(enc, 5, p) == pytest.approx(5 * p + 1.5 * p)
    assert sweep.flying_hold(SimpleNamespace(kind="encoder", dwell_s=0.2, counts=20), 3, p) == \
        pytest.approx(2 * p + 0.2 + 1.5 * p)
    # the dwell rule: seen done within two periods, then the dwell
    assert sweep.flying_hold(SimpleNamespace(kind="dwell", dwell_s=0.02), 3, p) == \
        pytest.approx(2 * p + 0.02)


def _turnarounds(scene_path: Path, rig: str, tmp_path: Path):
    scene, cfg = load_scene(scene_path), load_rig(rig_path(rig))
    rows = make_plan(scene, cfg).rows
    res = run_scene(scene_path, rig_path=rig_path(rig), out_dir=tmp_path / rig)
    assert res.status == "completed", res.reason
    with RunLog(tmp_path / rig / "runlog.sqlite") as log:
        streams = log.sweep_rows(res.run_id)
        frames = log.frames(res.run_id)
        events = log.events(res.run_id)
    return scene, cfg, rows, streams, frames, events


@pytest.mark.parametrize("rig", RIGS)
def test_a_flying_turnaround_waits_for_its_slower_path_and_no_longer(tmp_path, rig):
    scene, cfg, rows, streams, _frames, _ev = _turnarounds(box(tmp_path, "planar", 1), rig, tmp_path)
    period = 1.0 / scene.sample_hz
    hold = sweep.flying_hold(scene.settle, EngineOptions().stable_samples, period)
    ns = cfg.axes["ns"]
    flying = 0
    for i in range(len(rows) - 1):
        p, n = rows[i], rows[i + 1]
        if not sweep.reverses_into(p, n):
            continue
        flying += 1
        close = streams[i]["t_row0"] + max(w[1] for w in p.windows)
        # the E/W: from the last window's close (the row's end) down to rest, back to the start
        s = 1.0 if p.end_ew >= p.alpha0 else -1.0
        a1 = p.alpha0 + s * p.speed * p.duration
        down = (abs(p.end_ew - a1) - p.speed ** 2 / (2 * p.accel)) / p.speed + p.speed / p.accel
        up = sweep.Profile(0.0, p.end_ew, 0.0, n.end_ew, n.speed, n.accel).time_at(n.alpha0)
        # the N/S: from its command (the next row's first sample follows it) the step between
        # the lines, then the hold
        t_cut = streams[i + 1]["enc"][3][0]
        step = float(move_time(n.beta_at_alpha(p.end_ew) - p.beta_at_alpha(a1),
                               ns.max_speed, ns.accel))
        t0 = streams[i + 1]["t_row0"]
        assert t0 - close >= down + up - 0.002                      # the E/W cannot be faster
        # the slower path, plus bus time (commands, reads) and the step's length as the plan
        # puts it: no period of slack
        assert t0 <= max(close + down + up, t_cut + step + hold) + 0.02, (i, t0 - close)
    assert flying >= 6


@pytest.mark.parametrize("rig", RIGS)
def test_a_row_ends_and_the_n_s_steps_at_the_last_window_s_close(tmp_path, rig):
    # the loop takes a read at the close when it falls between two ticks (and one more at
    # once when a read straddled it): the row's last samples bracket the close, and the N/S
    # step is commanded there, within that bus time, not up to a period later (on sim, a
    # period later was 21-23 ms in this scene)
    scene, cfg, rows, streams, _f, _e = _turnarounds(box(tmp_path, "planar", 1), rig, tmp_path)
    cost = BusCost(cfg)
    read_s, cmd_s = cost.encoder_read(), cost.move_commands((0, 0))[0]
    late = []
    for i in range(len(rows) - 1):
        p = rows[i]
        if not sweep.reverses_into(p, rows[i + 1]):
            continue
        close = streams[i]["t_row0"] + max(w[1] for w in p.windows)
        t_ew, t_ns = streams[i]["enc"][0], streams[i]["enc"][3]
        assert min(t_ew[-1], t_ns[-1]) >= close - 1e-9, i       # the last window bracketed
        # the next row's first sample: after a straddling read, the read at the close, the
        # step's command and that sample's read
        late.append(streams[i + 1]["enc"][3][0] - close)
    assert len(late) >= 6
    bound = 3 * read_s + cmd_s + 0.001
    assert max(late) <= bound, (late, read_s, cmd_s)
    if rig != "sim-serial":          # (on RTU a read of both encoders takes 10 ms)
        assert bound < 0.5 / scene.sample_hz            # half a period at most


def test_a_row_started_before_the_n_s_settled_is_flagged(tmp_path, monkeypatch):
    # tall frames: the N/S step (0.29 s) outlasts the E/W reversal (0.22 s), so without a hold
    # the row starts as the step ends, the mirror still ringing
    monkeypatch.setattr(sweep, "flying_hold", lambda *a: 0.0)
    _s, _c, rows, _st, frames, events = _turnarounds(box(tmp_path, "x45", 2.5), "sim", tmp_path)
    firsts = {rows[i + 1].frames[0] for i in range(len(rows) - 1)
              if sweep.reverses_into(rows[i], rows[i + 1])}
    assert len(firsts) >= 3
    by_idx = {f["idx"]: f for f in frames}
    assert all(by_idx[i]["settle_ok"] == 0 for i in firsts)
    notes = [e for e in events if e["kind"] == "settle_timeout"]
    assert len(notes) == len(firsts) and all("flying turnaround" in e["message"] for e in notes)


@pytest.mark.parametrize("rig", RIGS)
def test_with_the_hold_a_standing_n_s_settles_before_the_row(tmp_path, rig):
    # x45: the N/S stands on the line, only its step's ringing can fail the settle rule
    _s, _c, rows, _st, frames, events = _turnarounds(box(tmp_path, "x45", 2.5), rig, tmp_path)
    assert sum(sweep.reverses_into(a, b) for a, b in zip(rows, rows[1:])) >= 3
    assert all(f["settle_ok"] == 1 for f in frames)
    assert not [e for e in events if e["kind"] == "settle_timeout"]


@pytest.mark.parametrize("rig", RIGS)
def test_every_last_window_is_bracketed_by_both_encoders_before_the_step(tmp_path, rig):
    # the row's end is the last window's close as the frames time it (the encoders' crossing
    # of the row start), not the profile's: on CANopen the two differ by more than the tick's
    # slack, and a row's last frame went unjudged
    scene = ROOT / "scenes" / "sector.toml"
    swept = dataclasses.replace(load_scene(scene), pattern="sweep")
    res = run_scene(scene, rig_path=rig_path(rig), out_dir=tmp_path / rig, scene=swept)
    assert res.status == "completed", res.reason
    with RunLog(tmp_path / rig / "runlog.sqlite") as log:
        frames = log.frames(res.run_id)
    assert len(frames) == 19
    for f in frames:
        for key in ("enc_cross_urad", "enc_along_urad", "enc_smear_urad"):
            assert f[key] is not None, (f["idx"], key)


def test_a_flag_after_a_flying_turnaround_gives_the_spread_it_saw(tmp_path):
    """The settle_timeout event names what the encoder rule saw: the N/S encoder's spread
    about the line over its last samples, above the rule's counts. For a streamed N/S
    (planar, 20 counts: its tracking as the row starts is what misses them) it says the rule
    then bounds the tracking too; x45's standing N/S (held to 3 counts, which its noise and
    ringing exceed) gets no such clause."""
    for mode, counts, streamed in (("x45", 3, False), ("planar", 20, True)):
        scene = box(tmp_path, mode, 2.5)
        scene.write_text(scene.read_text().replace("counts = 20", f"counts = {counts}"))
        _s, _c, rows, _st, frames, events = _turnarounds(scene, "sim", tmp_path / mode)
        assert any(r.streams_ns for r in rows) is streamed
        notes = [e["message"] for e in events if e["kind"] == "settle_timeout"]
        assert notes and len(notes) == sum(f["settle_ok"] == 0 for f in frames), mode
        for msg in notes:
            m = re.search(rf"within {counts} counts before the row started \((\d+) counts over "
                          r"its last (\d+) samples", msg)
            assert m and int(m.group(1)) > counts and int(m.group(2)) >= 2, msg
            assert ("the N/S is streamed, so the rule also bounds its tracking" in msg) is streamed
