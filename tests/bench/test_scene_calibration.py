"""Scenes that use a calibrated gimbal: ``[mirror] calibration = "cal.toml"`` (relative to the
scene file) and ``bench scan --calibration FILE``: validation naming file and key, the same
gimbal both ways, the simulated plant in the mode the calibration was fitted on, and the
calibration's content in the logged scene text (so a resume sees a changed file)."""
from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest

from bench.analysis.calibration_file import rig_identity, rig_identity_toml, rig_sha256
from bench.cli import main
from bench.scene.config import load_rig, load_scene
from bench.errors import InputError
from bench.model import Mirror
from bench.store.runlog import RunLog

ROOT = Path(__file__).resolve().parents[2]
POINT = (ROOT / "scenes" / "point.toml").read_text()


DEFAULT_RIG_IDENTITY = rig_identity(load_rig(None))


def cal_text(mirror: Mirror, nominal: str = "planar", mode: str = "general",
             rig: dict | None = DEFAULT_RIG_IDENTITY) -> str:
    """A hand-made calibration file of ``mirror``, recording ``rig`` (a rig_identity; the
    default simulated rig's) as the rig it was fitted on, or no rig (``rig=None``: as files
    written before calibrations recorded one)."""
    v = lambda x: "[" + ", ".join(repr(float(c)) for c in x) + "]"  # noqa: E731
    text = (f'[mirror]\nmode = "{mode}"\nouter_axis = {v(mirror.outer_axis)}\n'
            f"inner_axis = {v(mirror.inner_axis)}\nrest_normal = {v(mirror.rest_normal)}\n"
            f"beta0_deg = {math.degrees(mirror.beta0)!r}\nalpha0_deg = {math.degrees(mirror.alpha0)!r}\n"
            f'\n[calibration]\nnominal_mode = "{nominal}"\nrun_id = 1\n')
    if rig is not None:
        text += f'rig_sha256 = "{rig_sha256(rig)}"\n\n' + rig_identity_toml(rig)
    return text


GIMBAL = Mirror.planar().perturbed(outer_tilt=(30e-6, -10e-6), inner_tilt=(20e-6, 5e-6),
                                   beta0=40e-6, alpha0=-20e-6)


def scene_with(tmp_path, mirror_table: str, cal: str | None = None, name="point_cal"):
    if cal is not None:
        p = tmp_path / "cal" / "rig.toml"
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(cal)
    s = tmp_path / "scenes" / f"{name}.toml"
    s.parent.mkdir(parents=True, exist_ok=True)
    s.write_text(POINT.replace('[mirror]\nmode = "planar"', "[mirror]\n" + mirror_table))
    assert mirror_table in s.read_text()
    return s


def test_scene_key_loads_the_calibrated_gimbal_relative_to_the_scene(tmp_path):
    s = scene_with(tmp_path, 'calibration = "../cal/rig.toml"', cal_text(GIMBAL))
    sc = load_scene(s)
    assert sc.mirror_mode == "general" and sc.calibration.nominal == "planar"
    assert sc.calibration.path == str(s.parent / "../cal/rig.toml")
    assert len(sc.calibration.sha256) == 64 and sc.calibration.provenance["run_id"] == 1
    for v in ("outer_axis", "inner_axis", "rest_normal"):
        np.testing.assert_allclose(getattr(sc.mirror, v), getattr(GIMBAL, v), rtol=0, atol=1e-15)
    assert sc.mirror.beta0 == pytest.approx(40e-6, abs=1e-18)
    assert sc.mirror.alpha0 == pytest.approx(-20e-6, abs=1e-18)
    # mode = "general" may be said as well; an absolute path works too
    s2 = scene_with(tmp_path, f'mode = "general"\ncalibration = "{tmp_path / "cal/rig.toml"}"',
                    name="absolute")
    assert load_scene(s2).mirror.beta0 == pytest.approx(40e-6, abs=1e-18)


@pytest.mark.parametrize("table,key,needle", [
    ('calibration = "../cal/rig.toml"\nouter_axis = [1.0, 0.0, 0.0]', "mirror.outer_axis",
     "cannot be given with calibration (the calibration file sets the gimbal)"),
    ('calibration = "../cal/rig.toml"\nbeta0_deg = 0.1', "mirror.beta0_deg", "cannot be given with calibration"),
    ('mode = "planar"\ncalibration = "../cal/rig.toml"', "mirror.mode", "cannot be given with calibration"),
    ('calibration = 3', "mirror.calibration", "must be a string, got 3"),
    ('calibration = "../cal/none.toml"', "mirror.calibration", "no such file"),
])
def test_scene_key_errors_name_the_file_and_key(tmp_path, table, key, needle):
    s = scene_with(tmp_path, table, cal_text(GIMBAL))
    with pytest.raises(InputError) as ei:
        load_scene(s)
    assert ei.value.where == f"{s}:{key}" and needle in ei.value.message, str(ei.value)


@pytest.mark.parametrize("cal,needle", [
    (cal_text(GIMBAL, mode="planar"), 'rig.toml:mirror.mode: must be "general" in a calibration file'),
    (cal_text(GIMBAL, nominal="y46"), "rig.toml:calibration.nominal_mode: must be one of"),
    (cal_text(GIMBAL, rig=None).replace("[calibration]\n", "[calib]\n"),
     "rig.toml:calibration: required key is missing"),
    (cal_text(GIMBAL) + "[extra]\n", "rig.toml:extra: unknown key"),
    (cal_text(GIMBAL).replace("beta0_deg", "beta_deg"), "rig.toml:mirror.beta_deg: unknown key"),
    (cal_text(GIMBAL).replace("inner_axis = [", "inner_axis = [0.0, "), "rig.toml:mirror.inner_axis: must be an array of three"),
    (cal_text(GIMBAL).replace("inner_axis = [", "inner_axis = [-1.0, 1.0, 0.0] #").replace(
        "outer_axis = [", "outer_axis = [-0.5, 0.5, 0.0] #"),
     "rig.toml:mirror: not a valid gimbal: outer and inner axes are parallel"),
    ("[mirror\n", "rig.toml:1: TOML syntax error"),
    (cal_text(GIMBAL, rig=None) + 'encoder_minus_commanded_urad = { ns = "x", ew = 0.0 }\n',
     "rig.toml:calibration.encoder_minus_commanded_urad.ns: must be a number, got"),
    (cal_text(GIMBAL, rig=None) + "encoder_minus_commanded_urad = { ns = 1.0 }\n",
     "rig.toml:calibration.encoder_minus_commanded_urad.ew: required key is missing"),
    (cal_text(GIMBAL, rig=None) + "encoder_minus_commanded_urad = { ns = 1.0, ew = 1e9 }\n",
     "rig.toml:calibration.encoder_minus_commanded_urad.ew: must be in ["),
    (cal_text(GIMBAL).replace('rig_sha256 = "', 'rig_sha256 = "x'),
     "rig.toml:calibration.rig_sha256: must be 64 lower-case hex digits"),
    (cal_text(GIMBAL).split("\n[calibration.rig_identity]")[0],
     "rig.toml:calibration.rig_identity: required key is missing"),
])
def test_bad_calibration_file_names_both_files_and_key(tmp_path, capsys, cal, needle):
    s = scene_with(tmp_path, 'calibration = "../cal/rig.toml"', cal)
    with pytest.raises(InputError) as ei:
        load_scene(s)
    assert ei.value.where == f"{s}:mirror.calibration" and needle in ei.value.message, str(ei.value)
    # through the CLI: one line, exit 2 (plan with the scene key; scan with the flag)
    assert main(["plan", str(s)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err
    plain = scene_with(tmp_path, 'mode = "planar"', name="plain")
    assert main(["scan", str(plain), "--calibration", str(tmp_path / "cal/rig.toml"),
                 "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err, err


def test_scene_key_and_flag_scan_the_same_and_log_the_calibration(tmp_path, capsys):
    text = cal_text(GIMBAL)
    s = scene_with(tmp_path, 'calibration = "../cal/rig.toml"', text)
    plain = scene_with(tmp_path, 'mode = "planar"', name="plain")
    out = tmp_path / "out"
    assert main(["scan", str(s), "--out", str(out)]) == 0
    assert main(["scan", str(plain), "--out", str(out), "--calibration", str(tmp_path / "cal/rig.toml")]) == 0
    capsys.readouterr()
    with RunLog(out / "runlog.sqlite") as log:
        a, b = log.frames(1), log.frames(2)
        texts = [log.run(1)["scene_text"], log.run(2)["scene_text"]]
    # one gimbal, one plant, one seed: the same steps commanded and the same errors seen
    assert [f["cmd_steps_ns"] for f in a] == [f["cmd_steps_ns"] for f in b]
    assert [f["truth_err_urad"] for f in a] == [f["truth_err_urad"] for f in b]
    # the commanded N/S angle is the calibrated gimbal's inverse (to the step), not the planar
    target = (math.radians(3.0), math.radians(-4.5))
    step = 2 * math.pi / (12800 * 100)
    cal_beta = a[0]["cmd_beta"]
    assert abs(cal_beta - GIMBAL.inverse(*target)[0]) <= 0.5 * step + 1e-12
    assert abs(cal_beta - Mirror.planar().inverse(*target)[0]) > 5 * step
    sha = hashlib.sha256(text.encode()).hexdigest()
    assert all(f"(sha256 {sha})" in t for t in texts)


def test_plant_follows_the_nominal_mode_of_the_calibration(tmp_path, capsys):
    # a y45 gimbal calibrated on a y45 plant, scanned on the default (planar) simulated rig:
    # the plant must be y45 too, not the rig's planar default (errors of ~1e5 µrad otherwise)
    y = Mirror.y45()
    s = scene_with(tmp_path, 'calibration = "../cal/rig.toml"', cal_text(y, nominal="y45"))
    assert main(["scan", str(s), "--out", str(tmp_path / "out")]) == 0
    out = capsys.readouterr().out
    rms = float(out.split("rms ")[1].split()[0])
    assert rms < 200.0, out
