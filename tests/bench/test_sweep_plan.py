"""Continuous sweeps at plan time (bench.scene.sweep): rows, run-up and run-down, the N/S line
from the model's inverse, and what is refused before anything moves."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bench.cli import main
from bench.errors import InputError
from bench.scene.config import DEFAULT_RIG, load_rig, load_scene, rig_from_dict
from bench.scene.planner import make_plan
from bench.scene import sweep

D = math.radians
BOX = 'kind = "box"\new_min_deg = -6\new_max_deg = 6\nns_min_deg = -4\nns_max_deg = 4'


def scene_file(tmp_path, *, mirror="planar", scan="", frame="", crit="", name="s.toml"):
    p = tmp_path / name
    p.write_text(f'[mirror]\nmode = "{mirror}"\n[region]\n{BOX}\n[frame]\new_deg = 1\nns_deg = 1\n'
                 f'overlap = 0.1\n{frame}\n[scan]\npattern = "sweep"\n{scan}\n{crit}')
    return p


@pytest.fixture(scope="module")
def rig():
    return load_rig(None)


def plan_of(path, rig):
    return make_plan(load_scene(path), rig)


def test_rows_are_serpentine_constant_rate_lines_with_their_windows(tmp_path, rig):
    plan = plan_of(scene_file(tmp_path, scan="rate_deg_s = 10\nsample_hz = 50"), rig)
    rows = plan.rows
    assert [r.direction for r in rows] == [1 if i % 2 == 0 else -1 for i in range(len(rows))]
    assert sum(len(r.frames) for r in rows) == len(plan.frames)
    for r in rows:
        fr = [plan.frames[i] for i in r.frames]
        assert all(f.ns == r.ns for f in fr)
        assert r.rate == pytest.approx(D(10))
        assert r.duration == pytest.approx(abs(r.ew1 - r.ew0) / D(10))
        # windows: one frame width's crossing time, centred where the line crosses the centre
        for f, (o, c), tc in zip(fr, r.windows, r.centres):
            assert c - o == pytest.approx(D(1.0) / D(10))
            assert r.ideal_ew(tc) == pytest.approx(f.ew, abs=1e-12)
        # run-up: the ramp v^2/2a plus the cruise margin, on both ends
        assert r.runup == pytest.approx(r.speed ** 2 / (2 * r.accel) + r.speed * sweep.RUNUP_CRUISE_S)
        assert abs(r.start[1] - r.alpha0) == pytest.approx(r.runup, abs=0.5)
        # the profile reaches the row start at the row's speed after lead_s
        assert r.ew_steps_at(0.0) == pytest.approx(r.alpha0, abs=0.6)   # from a whole step
        assert r.ew_steps_at(-r.lead_s) == pytest.approx(r.start[1])
        assert r.ew_steps_at(r.duration + r.lead_s) == pytest.approx(r.end_ew)


@pytest.mark.parametrize("mode, streams", [("planar", True), ("y45", True), ("x45", False)])
def test_the_ns_axis_holds_the_line_by_the_model(tmp_path, rig, mode, streams):
    plan = plan_of(scene_file(tmp_path, mirror=mode, scan="rate_deg_s = 10"), rig)
    for r in plan.rows:
        # on the ns = 0 line the mirror's beta holds in every mode: nothing to stream
        assert r.streams_ns is (streams and abs(r.ns) > 1e-9)
        # the mechanical path, forward through the mirror, is the constant-ns line
        ax_n, ax_e = rig.axes["ns"], rig.axes["ew"]
        beta = r.path_beta / ax_n.steps_per_rad + ax_n.home
        alpha = r.path_alpha / ax_e.steps_per_rad + ax_e.home
        fwd = plan.scene.mirror.forward(beta, alpha)
        assert np.max(np.abs(np.asarray(fwd.ns) - r.ns)) < 1e-9
        assert np.max(np.abs(np.asarray(fwd.ew) - r.path_ew)) < 1e-9


def test_planar_rows_drift_as_the_issue_says(tmp_path, rig):
    # a row spanning +-9 deg E/W at fixed beta drifts the N/S optical angle by about 0.6 deg at
    # 4 deg N/S (planar): the beta that holds the line must change by that much
    p = tmp_path / "row.toml"
    p.write_text('[mirror]\nmode = "planar"\n[region]\nkind = "box"\new_min_deg = -9\new_max_deg = 9\n'
                 'ns_min_deg = 3.9\nns_max_deg = 4.1\n[frame]\new_deg = 1\nns_deg = 0.2\n'
                 '[scan]\npattern = "sweep"\nrate_deg_s = 10\n')
    plan = plan_of(p, rig)
    r = min(plan.rows, key=lambda r: abs(r.ns - D(4.0)))
    inside = (np.abs(r.path_ew) <= D(9.0))
    b = r.path_beta[inside] / rig.axes["ns"].steps_per_rad
    fixed = plan.scene.mirror.forward(np.full(2, b[np.argmin(np.abs(r.path_ew[inside]))]),
                                      np.array([r.path_alpha[inside][0], r.path_alpha[inside][-1]])
                                      / rig.axes["ew"].steps_per_rad)
    drift = math.degrees(float(np.max(np.abs(np.asarray(fixed.ns) - D(4.0)))))
    assert 0.4 < drift < 0.8


def test_default_rate_is_a_share_of_the_ew_axis_speed(tmp_path, rig):
    plan = plan_of(scene_file(tmp_path), rig)
    top = max(r.speed for r in plan.rows)
    assert top == pytest.approx(sweep.RATE_DEFAULT_SHARE * rig.axes["ew"].max_speed, rel=0.02)
    assert top <= rig.axes["ew"].max_speed


def test_a_rate_beyond_the_axis_is_refused(tmp_path, rig, capsys):
    p = scene_file(tmp_path, scan="rate_deg_s = 40")
    with pytest.raises(InputError) as exc:
        plan_of(p, rig).rows
    assert exc.value.where == f"{p}:scan.rate_deg_s"
    assert "above its max_speed 40000 steps/s" in str(exc.value)
    assert main(["plan", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "scan.rate_deg_s" in err and "Traceback" not in err


def test_a_run_up_beyond_a_soft_limit_is_refused(tmp_path):
    d = dict(DEFAULT_RIG)
    d["axes"] = {**DEFAULT_RIG["axes"], "ew": {**DEFAULT_RIG["axes"]["ew"], "soft_limits_deg": [-3.3, 3.3]}}
    tight = rig_from_dict(d, "tight.toml")
    p = scene_file(tmp_path, scan="rate_deg_s = 20")
    with pytest.raises(InputError) as exc:
        plan_of(p, tight).rows
    assert exc.value.where == f"{p}:scan.rate_deg_s"
    assert "run-up" in str(exc.value) and "beyond its soft limits" in str(exc.value)


def test_a_sample_rate_the_links_cannot_carry_is_refused(tmp_path):
    # RTU at 115200 baud: two encoder reads a tick, about 5 ms each
    serial = load_rig("rigs/sim-serial.toml")
    p = scene_file(tmp_path, scan="sample_hz = 150")
    plan = plan_of(p, serial)
    with pytest.raises(InputError) as exc:
        sweep.check_sampling(plan, plan.rows)
    assert exc.value.where == f"{p}:scan.sample_hz"
    assert "carry at most" in str(exc.value)
    ok = plan_of(scene_file(tmp_path, scan="sample_hz = 50", name="ok.toml"), serial)
    sweep.check_sampling(ok, ok.rows)


@pytest.mark.parametrize("text, key", [
    ('[scan]\npattern = "serpentine"\nrate_deg_s = 5\n', "scan.rate_deg_s"),
    ('[scan]\nsample_hz = 100\n', "scan.sample_hz"),
    ('[frame]\new_deg = 1\nns_deg = 1\nintegration_s = 0.01\n', "frame.integration_s"),
    ('[criteria]\nmax_smear_urad = 5\n', "criteria.max_smear_urad"),
    ('[scan]\npattern = "sweep"\napproach = "positive"\n', "scan.approach"),
])
def test_sweep_keys_outside_a_sweep_are_refused(tmp_path, text, key):
    p = tmp_path / "bad.toml"
    frame = "" if text.startswith("[frame]") else "[frame]\new_deg = 1\nns_deg = 1\n"
    p.write_text(f'[region]\n{BOX}\n{frame}{text}')
    with pytest.raises(InputError) as exc:
        load_scene(p)
    assert exc.value.where == f"{p}:{key}"


def test_plan_prints_the_rows_and_no_unreliable_note(tmp_path, capsys):
    p = scene_file(tmp_path, scan="rate_deg_s = 10\nsample_hz = 50")
    assert main(["plan", str(p)]) == 0
    out = capsys.readouterr().out
    assert "not yet reliable" not in out
    assert "sweep: 9 rows at 10.000 deg/s optical (scan.rate_deg_s)" in out
    assert "samples at 50 Hz; frame window 100.0 ms" in out
    assert "N/S streamed along 8 of 9 rows" in out   # not the ns = 0 row: beta holds it
    assert out.count("\n  row ") == 9
