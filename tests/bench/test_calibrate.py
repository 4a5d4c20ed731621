"""Pointing-model calibration (bench.analysis.calibrate, `bench calibrate`): synthetic fits recover a
known gimbal, degenerate terms are reported with what absorbs them, bad input is one line and
exit 2, and end to end on the simulated rig a calibrated scan points better."""
from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from bench.analysis.calibrate import TERMS, calibrate_run, effective_terms, fit_pointing, perturbed_mirror
from bench.scene.config import load_calibration
from bench.cli import main
from bench.scene.config import DEFAULT_RIG
from bench.errors import InputError
from bench.model import Mirror
from bench.store.runlog import RunLog
from fakes.plant import HiddenErrors

ROOT = Path(__file__).resolve().parents[2]
GRID = ROOT / "scenes" / "calibration_grid.toml"
# eight terms of tens of µrad, as a real bench's misalignments (TERMS order)
TRUE = np.array([40.0, -20.0, 30.0, -10.0, 25.0, 35.0, 20.0, -25.0]) * 1e-6


def poses(n_b=9, n_a=7, half_deg=5.0):
    b, a = np.meshgrid(np.radians(np.linspace(-half_deg, half_deg, n_b)),
                       np.radians(np.linspace(-half_deg, half_deg, n_a)))
    return b.ravel(), a.ravel()


def seen(mirror, b, a):
    f = mirror.forward(b, a)
    return np.asarray(f.ew), np.asarray(f.ns)


# -- synthetic ------------------------------------------------------------------------------------

@pytest.mark.parametrize("mode", ["planar", "y45", "x45"])
def test_noise_free_fit_recovers_the_separable_terms_to_1e_12_rad(mode):
    nom = Mirror.named(mode)
    b, a = poses()
    true = TRUE.copy()
    true[6:] = 0.0  # the mirror-normal tilts are not separable (next test)
    fit = fit_pointing(nom, b, a, *seen(perturbed_mirror(nom, true), b, a))
    assert sorted(TERMS[d] for d in fit.absorbed) == ["normal_tilt_a", "normal_tilt_b"]
    assert np.max(np.abs(fit.params - true)) < 1e-12
    assert fit.rms_after < 1e-6          # µrad
    assert fit.rms_before > 30.0         # the nominal model misses them by tens of µrad
    assert fit.frames == 63 and fit.iterations <= 5


@pytest.mark.parametrize("mode,absorbed_b", [
    ("planar", {"beta0": 1.0, "inner_tilt_a": -math.sqrt(0.5), "inner_tilt_b": math.sqrt(0.5)}),
    ("y45", {"beta0": math.sqrt(2), "inner_tilt_b": math.sqrt(2)}),
    ("x45", {"beta0": -math.sqrt(2), "inner_tilt_a": -math.sqrt(2)}),
])
def test_degenerate_terms_are_reported_and_absorbed(mode, absorbed_b):
    # the normal tilted about the inner axis is an alpha index offset (Mirror.perturbed);
    # inner axis and normal turned together about the outer axis are a beta index offset
    nom = Mirror.named(mode)
    b, a = poses()
    fit = fit_pointing(nom, b, a, *seen(perturbed_mirror(nom, TRUE), b, a))
    ia, ib = TERMS.index("normal_tilt_a"), TERMS.index("normal_tilt_b")
    assert set(fit.absorbed) == {ia, ib}
    assert fit.absorbed[ia] == pytest.approx({TERMS.index("alpha0"): -1.0}, abs=1e-6)
    assert fit.absorbed[ib] == pytest.approx({TERMS.index(k): v for k, v in absorbed_b.items()},
                                             abs=1e-6)
    assert fit.absorbed_text(ia) == "-1 alpha0"
    assert np.all(np.isnan(fit.sigma[[ia, ib]])) and fit.params[ia] == fit.params[ib] == 0.0
    # the kept terms take up the dropped ones exactly (to second order in 50 µrad)
    assert np.max(np.abs(fit.params - effective_terms(fit, TRUE))) < 5e-9
    assert fit.rms_after < 1e-3
    # two exact null directions of the eight-term Jacobian (column-scaled), the rest well above
    sv = fit.singular_values
    assert sv[-1] < 1e-9 and sv[-2] < 1e-9 and sv[-3] > 1e-2


def test_uncertainties_match_the_noise():
    nom = Mirror.planar()
    b, a = poses(15, 13, 9.0)
    true = TRUE.copy()
    true[6:] = 0.0
    ew, ns = seen(perturbed_mirror(nom, true), b, a)
    rng = np.random.default_rng(7)
    noise = 1e-6
    fit = fit_pointing(nom, b, a, ew + rng.normal(0, noise, ew.size), ns + rng.normal(0, noise, ns.size))
    assert fit.residual_sigma == pytest.approx(noise, rel=0.1)
    k = fit.kept
    z = (fit.params[k] - true[k]) / fit.sigma[k]
    assert np.all(np.abs(z) < 3.5), dict(zip((TERMS[i] for i in k), z))
    # index offsets are pinned to a fraction of the noise; the outer-axis tilt a and the
    # inner-axis rotation about the outer axis only by the ±9° lever: loosely
    assert fit.sigma[0] < 0.2e-6 and fit.sigma[1] < 0.2e-6
    assert fit.sigma[2] > 10 * fit.sigma[3]


def test_too_few_frames_is_bad_input():
    b, a = poses(2, 2)
    with pytest.raises(InputError, match="4 frames with truth-sensor data; a pointing model "
                                         "needs at least 5"):
        fit_pointing(Mirror.planar(), b, a, *seen(Mirror.planar(), b, a))


# -- fabricated run logs (fast: no rig) -----------------------------------------------------------

FAKE_RIG = {**DEFAULT_RIG, "name": "fake-rig"}
PLANAR_SCENE = '[mirror]\nmode = "planar"\n[region]\nkind = "point"\new_deg = 0.0\nns_deg = 0.0\n'


def fake_run(log, mirror, b, a, *, truth=True, status="completed", enc_offset=(0.0, 0.0),
             rig_text=json.dumps(FAKE_RIG)):
    """A run whose frames were reached at true angles b, a (encoders read them + enc_offset,
    commanded = true) and seen by a perfect truth sensor, on the rig of ``rig_text``."""
    rid = log.start_run(scene_path="scenes/fake.toml", scene_text=PLANAR_SCENE,
                        rig_text=rig_text, rig_path="rigs/fake.toml")
    ew, ns = seen(mirror, b, a)
    recs = []
    for i in range(len(b)):
        r = {"repeat": 0, "idx": i, "cmd_beta": float(b[i]), "cmd_alpha": float(a[i]),
             "enc_beta": float(b[i] + enc_offset[0]), "enc_alpha": float(a[i] + enc_offset[1]),
             "settle_ok": 1}
        if truth:
            r.update(truth_ew=float(ew[i]), truth_ns=float(ns[i]))
        recs.append(r)
    log.log_frames(rid, recs)
    if status != "running":
        log.finish(rid, status)
    return rid


def test_calibrate_run_from_a_log_gives_command_frame_offsets(tmp_path):
    nom = Mirror.planar()
    true = TRUE.copy()
    true[6:] = 0.0
    b, a = poses()
    with RunLog(tmp_path / "runlog.sqlite") as log:
        rid = fake_run(log, perturbed_mirror(nom, true), b, a, enc_offset=(30e-6, -12e-6))
        cal = calibrate_run(log, rid)
    # encoder frame: the encoders read 30 / -12 µrad high, so the index offsets come out lower
    assert cal.fit.params[0] == pytest.approx(true[0] - 30e-6, abs=1e-12)
    assert cal.fit.params[1] == pytest.approx(true[1] + 12e-6, abs=1e-12)
    assert cal.command_offsets == pytest.approx((true[0], true[1]), abs=1e-12)
    assert cal.commanded_rms < 1e-6 and cal.rig_name == "fake-rig" and cal.nominal_mode == "planar"
    # the file round-trips: the scanning gimbal is the true one
    path = tmp_path / "cal.toml"
    main_args = ["calibrate", str(rid), "--log", str(tmp_path / "runlog.sqlite"), "--out", str(path)]
    assert main(main_args) == 0
    loaded = load_calibration(path)
    want = perturbed_mirror(nom, true)
    got = loaded.mirror
    for v in ("outer_axis", "inner_axis", "rest_normal"):
        np.testing.assert_allclose(getattr(got, v), getattr(want, v), atol=1e-12)
    assert got.beta0 == pytest.approx(true[0], abs=1e-12)
    assert got.alpha0 == pytest.approx(true[1], abs=1e-12)
    prov = tomllib.loads(path.read_text())["calibration"]
    assert prov["run_id"] == rid and prov["frames"] == 63 and prov["angles"] == "encoder"
    assert prov["not_separable"]["normal_tilt_a"] == "-1 alpha0"
    assert set(prov["terms"]) == set(TERMS[:6])


def _one_line_exit_2(capsys, args, needle):
    code = main(args)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err, err
    return err


def test_cli_bad_input_is_one_line_exit_2(tmp_path, capsys):
    db = tmp_path / "runlog.sqlite"
    b, a = poses()
    with RunLog(db) as log:
        good = fake_run(log, Mirror.planar(), b, a)
        no_truth = fake_run(log, Mirror.planar(), b, a, truth=False)
        few = fake_run(log, Mirror.planar(), b[:3], a[:3])
        running = fake_run(log, Mirror.planar(), b, a, status="running")
    base = ["--log", str(db), "--out", str(tmp_path / "c.toml")]
    _one_line_exit_2(capsys, ["calibrate", "99", *base], "no run 99")
    _one_line_exit_2(capsys, ["calibrate", "x1", *base], "must be a run id or 'last'")
    _one_line_exit_2(capsys, ["calibrate", "1", "--log", str(tmp_path / "none.sqlite")],
                     "none.sqlite: no such run log")
    _one_line_exit_2(capsys, ["calibrate", str(no_truth), *base],
                     f"run {no_truth} has no truth-sensor data (63 frames)")
    _one_line_exit_2(capsys, ["calibrate", str(few), *base], "3 frames with truth-sensor data")
    _one_line_exit_2(capsys, ["calibrate", str(running), *base], "is running, not completed")
    assert not (tmp_path / "c.toml").exists()
    # the good run, as JSON; "last" is the newest run (the running one: refused above)
    assert main(["calibrate", str(good), *base, "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["run_id"] == good and d["frames"] == 63 and d["residual_after_urad"]["rms"] < 1e-6
    assert sorted(d["not_separable"]) == ["normal_tilt_a", "normal_tilt_b"]
    assert d["file"] == str(tmp_path / "c.toml")


# -- end to end on the simulated rig --------------------------------------------------------------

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
[settle]
kind = "encoder"
counts = 10
dwell_s = 0.01
timeout_s = 1.0
[criteria]
rms_urad = {rms}
"""


def _rms(frames, col="truth_err_urad"):
    v = np.array([f[col] for f in frames], dtype=float)
    return float(np.sqrt(np.mean(v * v)))


def test_calibrated_scan_on_the_simulated_rig(tmp_path, capsys):
    out = tmp_path / "runs"
    db = out / "runlog.sqlite"
    assert main(["scan", str(GRID), "--out", str(out)]) == 0
    cal_path = tmp_path / "cal" / "sim.toml"
    assert main(["calibrate", "last", "--log", str(db), "--out", str(cal_path)]) == 0
    text = capsys.readouterr().out
    assert "126 frames on encoder angles" in text and "normal_tilt_a = -1 alpha0" in text
    assert f"wrote {cal_path}" in text
    assert "fitted on rig 'sim' (rig_sha256 " in text and "encoder zeros 0 / 0 counts" in text

    # the fit against the plant's hidden errors (the default rig: seed 1, home 0, zero 0)
    h = HiddenErrors.draw(DEFAULT_RIG["seed"])
    true_enc = np.array([-h.ns_encoder_zero, -h.ew_encoder_zero, *h.outer_axis_tilt,
                         *h.inner_axis_tilt, *h.normal_tilt])
    with RunLog(db) as log:
        cal = calibrate_run(log, 1)
    fit = cal.fit
    assert fit.frames == 126 and cal.frames_left_out == 0
    want = effective_terms(fit, true_enc)
    z = (fit.params[fit.kept] - want[fit.kept]) / fit.sigma[fit.kept]
    assert np.all(np.abs(z) < 3.0), dict(zip((TERMS[k] for k in fit.kept), z))
    # index offsets to a quarter of a µrad, in both frames (commanded: the home-switch zero).
    # Since the encoder settle samples at a fixed rate (2 ms start to start), it ends on the
    # first sample the rule allows, with the mirror still moving 2.8 / 2.1 counts/ms RMS (ns /
    # ew; 1.8 / 1.2 when it sampled 4 ms apart), read 1.5 / 0.5 ms before the truth sensor on
    # the 1 ms Modbus TCP transactions: the fit's residual is 3.5 µrad RMS (was 1.8) and the
    # offsets' sigma 0.24 µrad (was under 0.2)
    assert fit.sigma[0] < 0.3e-6 and fit.sigma[1] < 0.3e-6
    b0_cmd, a0_cmd = cal.command_offsets
    want_cmd = effective_terms(fit, [h.ns_zero, h.ew_zero, *true_enc[2:]])
    assert abs(b0_cmd - want_cmd[0]) < 1e-6 and abs(a0_cmd - want_cmd[1]) < 1e-6  # ± backlash mean
    assert fit.rms_before > 100.0 and fit.rms_after < 4.0       # µrad, encoder angles (3.5: the settle above)

    # scan a box: nominal mirror, then the calibration through the scene key
    (tmp_path / "box.toml").write_text(BOX.format(mirror='mode = "planar"', rms=200.0))
    (tmp_path / "box_cal.toml").write_text(BOX.format(mirror='calibration = "cal/sim.toml"', rms=30.0))
    assert main(["scan", str(tmp_path / "box.toml"), "--out", str(out)]) == 0
    assert main(["scan", str(tmp_path / "box_cal.toml"), "--out", str(out)]) == 0
    with RunLog(db) as log:
        before, after = log.frames(2), log.frames(3)
        assert "# mirror: calibration" in log.run(3)["scene_text"]
    with RunLog(db) as log:  # every planned frame logged (80 since the planner's finer pass)
        planned = log.run(2)["planned_frames"]
    assert len(before) == len(after) == planned == 80
    rms_before, rms_after = _rms(before), _rms(after)
    # measured 95.7 -> 24.5 µrad. What is left is the gear backlash (20 µrad dead band: the
    # mirror lags the commanded angle by ±10 µrad with the approach direction, ~2x in the
    # optics), which no pointing model removes: the encoders see it, and the fitted model on
    # the encoder angles predicts the truth sensor to ~1.3 µrad on these new poses when both
    # are read at one moment. They are not since the fakes charge the wire: the default rig's
    # Modbus TCP latency (1 ms a transaction, half each way) samples the ew encoder 0.5 ms and
    # the ns encoder 1.5 ms before the truth sensor, while the mirror still rings inside the
    # settle window (10 counts = 3.7 µrad mechanical). Measured: 3.58 µrad RMS, max 6.41; the
    # mirror moved 3.49 µrad RMS (optical) between those samples (the plant's angles at each
    # sample), and with that motion removed 1.30 RMS, max 2.75; with the four links'
    # latency_s set to 0 the old bounds (3.0, 6.0) hold.
    assert rms_before > 50.0
    assert rms_after < 30.0 and rms_after < rms_before / 3
    m = fit.mirror  # encoder frame
    eb, ea = (np.array([f[c] for f in after]) for c in ("enc_beta", "enc_alpha"))
    ew, ns = seen(m, eb, ea)
    d = np.hypot(ew - [f["truth_ew"] for f in after], ns - [f["truth_ns"] for f in after]) * 1e6
    assert float(np.sqrt(np.mean(d * d))) < 4.5 and float(d.max()) < 8.0


# -- frames and provenance of a calibration (fast: fabricated logs) -------------------------------

@pytest.mark.parametrize("angles", ["encoder", "commanded"])
def test_one_gimbal_in_two_frames(tmp_path, angles):
    # encoders read 30 / -12 µrad above the commanded angles: whatever the angles fitted on,
    # the encoder-frame gimbal takes the encoder angles and the commanded-frame one the
    # commanded angles to the same line of sight, in the fit and in the file
    nom = Mirror.planar()
    true = TRUE.copy()
    true[6:] = 0.0
    b, a = poses()
    emc = (30e-6, -12e-6)
    with RunLog(tmp_path / "runlog.sqlite") as log:
        rid = fake_run(log, perturbed_mirror(nom, true), b, a, enc_offset=emc)
        cal = calibrate_run(log, rid, angles=angles)
    assert cal.command_offsets == pytest.approx((true[0], true[1]), abs=1e-12)
    assert cal.encoder_offsets == pytest.approx((true[0] - emc[0], true[1] - emc[1]), abs=1e-12)
    from bench.analysis.calibration_file import write_calibration

    loaded = load_calibration(write_calibration(cal, tmp_path / "cal.toml"))
    assert loaded.encoder_minus_commanded == pytest.approx(emc, abs=1e-15)
    want = np.asarray(perturbed_mirror(nom, true).forward(b, a).los)
    for m, (bb, aa) in ((cal.mirror, (b, a)), (cal.encoder_mirror, (b + emc[0], a + emc[1])),
                        (loaded.mirror, (b, a)), (loaded.encoder_mirror, (b + emc[0], a + emc[1]))):
        np.testing.assert_allclose(np.asarray(m.forward(bb, aa).los), want, atol=1e-11)


def test_the_rig_is_read_back_from_each_way_a_run_log_records_it():
    import dataclasses

    from bench.analysis.calibration_file import rig_identity, rig_sha256, run_rig_identity
    from bench.scene.config import load_rig, rig_from_dict

    sim = load_rig(ROOT / "rigs" / "sim.toml")
    want = rig_identity(sim)
    assert want["encoders.ns.zero_counts"] == 0 and want["axes.ew.steps_per_rev"] == 12800.0
    assert want["encoders.ew.counts_per_rev"] == 2.0 ** 24 and want["mounting_deg"] == [0.0] * 3
    # the rig file's text, the built-in rig's JSON (the same rig: the same identity) and the
    # JSON of a rig config with no file behind it
    texts = [(ROOT / "rigs" / "sim.toml").read_text(), json.dumps(DEFAULT_RIG, sort_keys=True),
             json.dumps(dataclasses.asdict(rig_from_dict(DEFAULT_RIG, "built")), default=str)]
    for text in texts:
        assert run_rig_identity({"id": 1, "rig_text": text, "rig_path": "x"}) == want
    # what the identity holds changes its hash; what it leaves out does not
    other = {**DEFAULT_RIG, "mounting_deg": [0.0, 0.0, 0.1]}
    assert rig_sha256(rig_identity(rig_from_dict(other, "o"))) != rig_sha256(want)
    no_truth = {k: v for k, v in DEFAULT_RIG.items() if k != "truth"}
    no_truth["axes"] = {r: {**v, "max_speed_steps_s": 20000, "params": {"profile": "leadshine_cs2rs", "unit": 9}}
                        for r, v in DEFAULT_RIG["axes"].items()}
    assert rig_identity(rig_from_dict(no_truth, "n")) == want


def test_a_run_whose_rig_cannot_be_read_is_bad_input(tmp_path, capsys):
    db = tmp_path / "runlog.sqlite"
    b, a = poses()
    with RunLog(db) as log:
        rid = fake_run(log, Mirror.planar(), b, a, rig_text="not a rig")
        rid2 = fake_run(log, Mirror.planar(), b, a, rig_text=json.dumps({"name": "x"}))
    base = ["--log", str(db), "--out", str(tmp_path / "c.toml")]
    _one_line_exit_2(capsys, ["calibrate", str(rid), *base],
                     "the run's logged rig text is neither TOML nor JSON")
    _one_line_exit_2(capsys, ["calibrate", str(rid2), *base],
                     "the run's logged rig is not a valid rig today: run 2 rig rigs/fake.toml:axes: "
                     "required key is missing")
    assert not (tmp_path / "c.toml").exists()
