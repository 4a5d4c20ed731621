"""A calibrated scan compares in the calibration's frames, and a calibration knows its rig.

On every simulated rig (the encoders sit on the mirror shaft: backlash is inside them), after
`bench calibrate`, the calibrated full disk's encoder-based error (encoder angles through the
encoder-frame gimbal) must agree with the truth sensor's; with the truth sensor removed from
the rig, the same encoder figures and the same verdict. A calibration file records the rig it
was fitted on: `bench scan` refuses another rig (exit 2, naming each difference, nothing
created) unless --force-calibration, which the run log records as an event; a file that
records no rig (older files) is refused with the command that refits it.

Cost: one calibration grid and one full disk per rig (module-scoped, built on first use).
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from bench.scene.config import load_calibration, load_scene
from bench.cli import main
from bench.run.session import run_scene
from bench.store.runlog import RunLog

ROOT = Path(__file__).resolve().parents[2]
GRID = ROOT / "scenes" / "calibration_grid.toml"
RIGS = ("sim", "sim-serial", "sim-can")
# the full disk with limits a calibrated scan meets on the truth sensor (max ~41, RMS ~34
# µrad on the simulated rigs) and encoder angles counted in the wrong frame do not (~120, ~90)
CRITERIA = "max_urad = 60.0\nrms_urad = 45.0\np9973_urad = 55.0\nmax_rotation_urad = 200.0\n"


def _full_disk(tmp: Path) -> Path:
    text = (ROOT / "scenes" / "full_disk.toml").read_text()
    head, _, tail = text.partition("[criteria]")
    tail = tail[tail.index("\n[output]"):]
    p = tmp / "full_disk_tight.toml"
    p.write_text(head + "[criteria]\n" + CRITERIA + "max_frame_time_s = 0.5\n" + tail)
    return p


def _without_truth(rig: Path, tmp: Path) -> Path:
    text = rig.read_text()
    start = text.index("\n[truth]")
    end = text.find("\n[", start + 1)
    p = tmp / f"{rig.stem}-no-truth.toml"
    p.write_text(text[:start + 1] + (text[end + 1:] if end >= 0 else ""))
    assert "[truth]" not in p.read_text() and "[encoders.ew]" in p.read_text()
    return p


class Calibrated:
    """One rig's calibration grid, calibration file and calibrated full disk."""

    def __init__(self, name: str, tmp: Path):
        self.name, self.tmp = name, tmp
        self.rig = ROOT / "rigs" / f"{name}.toml"
        self.out = tmp / "runs"
        self.db = self.out / "runlog.sqlite"
        self.cal = tmp / "cal.toml"
        self.scene = _full_disk(tmp)
        # (sim-serial's misalignments fail the grid's pre-calibration limits: exit 1)
        assert main(["scan", str(GRID), "--rig", str(self.rig), "--out", str(self.out)]) in (0, 1)
        assert main(["calibrate", "last", "--log", str(self.db), "--out", str(self.cal)]) == 0
        self.disk = run_scene(self.scene, rig_path=self.rig, out_dir=self.out,
                              calibration=self.cal)
        with RunLog(self.db) as log:
            self.frames = log.frames(self.disk.run_id)


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    made: dict[str, Calibrated] = {}

    def get(name: str) -> Calibrated:
        if name not in made:
            made[name] = Calibrated(name, tmp_path_factory.mktemp(name))
        return made[name]
    return get


def _rms(frames, col):
    v = np.array([f[col] for f in frames], dtype=float)
    return float(np.sqrt(np.mean(v * v)))


# The full disk's 20 ms dwell leaves the mirror ringing, so the encoders and the truth sensor
# agree only if they sample it at (nearly) one instant. On sim-serial the encoders are Modbus
# RTU at 115200 baud, read one after the other (ns, then ew; each samples as its request
# ends: t + 2.51 ms, t + 7.63 ms), and the ELCOMAT, on its own 9600-baud line, measures as its
# command begins. Read after the encoders, it sampled 2.61 ms after the ew encoder (the ew
# answer on the wire), in which the mirror moves 8.35 µrad RMS (ew): encoder 33.5 vs truth
# 27.0 µrad RMS, outside the 5 µrad. The engine's paired read (bench.run.motion
# _read_paired) sends the ELCOMAT's command when the ew encoder samples, its line beside
# the RTU line (drivers/autocollimator_split.py; on the simulated clock the two lines' wire
# times run side by side, fakes/elcomat.py clause 18): encoder 32.50 vs truth 31.88 (sim
# 19.46 / 19.57, sim-can 36.78 / 36.81; this test prints them: pytest -s -k agrees).
@pytest.mark.parametrize("rig", RIGS)
def test_calibrated_full_disk_encoder_error_agrees_with_the_truth_sensor(calibrated, rig):
    c = calibrated(rig)
    s = c.disk.summary
    assert c.disk.status == "completed" and len(c.frames) == s["frames"] > 50
    enc, truth = s["encoder_urad"]["rms"], s["truth_urad"]["rms"]
    print(f"{rig}: calibrated full disk, encoder {enc:.2f} vs truth {truth:.2f} µrad RMS")
    assert abs(enc - truth) < 5.0, (rig, enc, truth)
    assert abs(s["encoder_urad"]["max"] - s["truth_urad"]["max"]) < 10.0
    assert _rms(c.frames, "enc_err_urad") == pytest.approx(enc, rel=1e-12)
    assert c.disk.verdict.passed, c.disk.verdict.line()
    # the logged encoder line of sight is the encoder angles through the encoder-frame
    # gimbal, whose index offsets are the commanded-frame ones less encoder minus commanded
    cal = load_calibration(c.cal)
    d_b, d_a = cal.encoder_minus_commanded
    assert cal.encoder_mirror.beta0 == pytest.approx(cal.mirror.beta0 - d_b, abs=1e-15)
    assert cal.encoder_mirror.alpha0 == pytest.approx(cal.mirror.alpha0 - d_a, abs=1e-15)
    f = c.frames[len(c.frames) // 2]
    los = np.asarray(cal.encoder_mirror.forward(f["enc_beta"], f["enc_alpha"]).los)
    np.testing.assert_allclose(los, [f["enc_los_x"], f["enc_los_y"], f["enc_los_z"]], atol=1e-14)


def test_without_the_truth_sensor_the_same_encoder_figures_and_verdict(calibrated, tmp_path):
    c = calibrated("sim")
    rig = _without_truth(c.rig, tmp_path)
    res = run_scene(c.scene, rig_path=rig, out_dir=tmp_path / "runs", calibration=c.cal)
    s, s0 = res.summary, c.disk.summary
    assert s["source"] == "encoder" and "truth_urad" not in s and s0["source"] == "truth"
    # the same plant, seed and commands, but not the same moments: each truth reading takes
    # its wire time (the ELCOMAT's command and answer, about 26 ms at 9600 baud), during which
    # the mirror rings on, so the encoders are read at other phases of the ring
    assert s["encoder_urad"]["n"] == s0["encoder_urad"]["n"] == len(c.frames)
    for k in ("max", "rms", "p9973"):
        assert s["encoder_urad"][k] == pytest.approx(s0["encoder_urad"][k], rel=0.15), \
            (k, s["encoder_urad"], s0["encoder_urad"])
    # judged on the encoders now, the verdict is the one the truth sensor gave
    assert s["pointing_urad"] == s["encoder_urad"]
    assert res.verdict.passed == c.disk.verdict.passed is True
    assert [(k.name, k.passed) for k in res.verdict.checks] == \
        [(k.name, k.passed) for k in c.disk.verdict.checks]


def test_the_same_frames_without_their_truth_readings_give_the_same_encoder_figures(calibrated):
    """The comparison layer, apart from the timing: the calibrated disk's logged frames with
    their truth columns taken away give exactly the encoder figures they gave with them, and
    judged on them, the verdict the truth sensor gave."""
    from bench.analysis.compare import summarize
    from bench.analysis.verdict import judge

    c = calibrated("sim")
    s0 = c.disk.summary
    bare = [{k: v for k, v in f.items() if not k.startswith("truth")} for f in c.frames]
    assert all(f.get("truth_err_urad") is not None for f in c.frames)  # (there were some)
    s = summarize(bare)
    assert s["source"] == "encoder" and s["encoder_urad"] == s0["encoder_urad"]
    assert s["pointing_urad"] == s0["encoder_urad"]
    crit = load_scene(c.scene).criteria
    v, v0 = judge(s, crit), judge(summarize(c.frames), crit)
    assert v.passed == v0.passed == c.disk.verdict.passed is True
    assert [k.name for k in v.checks] == [k.name for k in v0.checks]


def _point(tmp: Path, mirror: str | None = None) -> Path:
    text = (ROOT / "scenes" / "point.toml").read_text().replace("repeats = 20", "repeats = 2")
    if mirror is not None:
        text = text.replace('[mirror]\nmode = "planar"', "[mirror]\n" + mirror)
        assert mirror in text
    p = tmp / "point.toml"
    p.write_text(text)
    return p


def _refused(capsys, args, out: Path) -> str:
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("bench: ") and "Traceback" not in err, err
    assert not out.exists()  # refused before anything was created, let alone moved
    return err


def test_a_calibration_from_another_rig_is_refused_naming_the_difference(calibrated, tmp_path, capsys):
    c = calibrated("sim")
    capsys.readouterr()  # the fixture's own scans (when this test is the first to use it)
    out = tmp_path / "runs"
    point = _point(tmp_path)
    err = _refused(capsys, ["scan", str(point), "--rig", str(ROOT / "rigs" / "sim-serial.toml"),
                            "--out", str(out), "--calibration", str(c.cal)], out)
    assert f"bench: {c.cal}:calibration.rig_sha256: was fitted on rig 'sim', not on this one" in err
    for diff in ("name 'sim' there, 'sim-serial' here", "seed 1 there, 2 here",
                 "axes.ns.driver 'modbus-drive' there, 'zaber-ascii' here"):
        assert diff in err, err
    assert "encoders.ns.zero_counts" not in err and "--force-calibration" in err
    # the scene key is checked the same way
    (tmp_path / "cal.toml").write_text(c.cal.read_text())
    keyed = _point(tmp_path, 'calibration = "cal.toml"')
    err = _refused(capsys, ["scan", str(keyed), "--rig", str(ROOT / "rigs" / "sim-can.toml"),
                            "--out", str(out)], out)
    assert "seed 1 there, 3 here" in err and "axes.ns.driver 'modbus-drive' there, 'cia402' here" in err
    # the encoder zeros and the mounting of the same rig, edited: named with both values
    rig = tmp_path / "sim-edited.toml"
    rig.write_text(c.rig.read_text().replace('seed = 1\n', 'seed = 1\nmounting_deg = [0.0, 0.5, 0.0]\n')
                   .replace("zero_counts = 0\nparams = { profile = \"briter_multiturn\", unit = 3 }",
                            "zero_counts = 1200\nparams = { profile = \"briter_multiturn\", unit = 3 }"))
    err = _refused(capsys, ["scan", str(point), "--rig", str(rig), "--out", str(out),
                            "--calibration", str(c.cal)], out)
    assert "mounting_deg [0.0, 0.0, 0.0] there, [0.0, 0.5, 0.0] here" in err, err
    assert "encoders.ns.zero_counts 0 there, 1200 here" in err and "encoders.ew" not in err, err
    assert "name 'sim'" not in err and "seed" not in err


def test_force_calibration_scans_and_the_log_records_the_override(calibrated, tmp_path, capsys):
    c = calibrated("sim")
    out = tmp_path / "runs"
    code = main(["scan", str(_point(tmp_path)), "--rig", str(ROOT / "rigs" / "sim-serial.toml"),
                 "--out", str(out), "--calibration", str(c.cal), "--force-calibration"])
    assert code in (0, 1)
    err = capsys.readouterr().err
    with RunLog(out / "runlog.sqlite") as log:
        events = log.events(1, "calibration_forced")
        assert len(log.frames(1)) == 2
    assert len(events) == 1, events
    msg = events[0]["message"]
    assert msg.startswith(f"--force-calibration: scanning with calibration {c.cal}, which was "
                          "fitted on rig 'sim'") and "seed 1 there, 2 here" in msg
    assert f"warning: {msg}" in err


def test_a_calibration_that_records_no_rig_is_refused_with_how_to_refit(calibrated, tmp_path, capsys):
    c = calibrated("sim")
    old = tmp_path / "old.toml"
    text = c.cal.read_text()
    text = re.sub(r'rig_sha256 = "[0-9a-f]+"\n', "", text.split("\n[calibration.rig_identity]")[0])
    old.write_text(text)
    assert load_calibration(old).rig_sha256 is None  # an older file still loads ...
    out = tmp_path / "runs"
    point = _point(tmp_path)
    err = _refused(capsys, ["scan", str(point), "--out", str(out), "--calibration", str(old)], out)
    assert f"bench: {old}:calibration: records no rig it was fitted on" in err
    refit = f"bench calibrate 1 --log {c.db} --out {old}"
    assert f"refit it: {refit}" in err and "--force-calibration" in err, err
    # ... is used when forced ...
    assert main(["scan", str(point), "--out", str(out), "--calibration", str(old),
                 "--force-calibration"]) in (0, 1)
    capsys.readouterr()
    with RunLog(out / "runlog.sqlite") as log:
        assert "records no rig" in log.events(1, "calibration_forced")[0]["message"]
    # ... and the command the message gives refits it with its rig
    assert main(refit.split()[1:]) == 0
    capsys.readouterr()
    assert load_calibration(old).rig_identity["name"] == "sim"
    assert main(["scan", str(point), "--out", str(out), "--calibration", str(old)]) in (0, 1)
    with RunLog(out / "runlog.sqlite") as log:
        assert log.events(2, "calibration_forced") == []


def test_an_edited_rig_record_is_refused(calibrated, tmp_path, capsys):
    c = calibrated("sim")
    edited = tmp_path / "edited.toml"
    edited.write_text(c.cal.read_text().replace('"encoders.ns.zero_counts" = 0',
                                                '"encoders.ns.zero_counts" = 7'))
    out = tmp_path / "runs"
    err = _refused(capsys, ["scan", str(_point(tmp_path)), "--out", str(out), "--calibration",
                            str(edited)], out)
    assert "encoders.ns.zero_counts 7 there, 0 here" in err, err
    # the record left as it is but the hash changed: the record no longer vouches for itself
    edited.write_text(re.sub(r'rig_sha256 = "[0-9a-f]{64}"', 'rig_sha256 = "' + "0" * 64 + '"',
                             c.cal.read_text()))
    err = _refused(capsys, ["scan", str(_point(tmp_path)), "--out", str(out), "--calibration",
                            str(edited)], out)
    assert "its rig_identity table does not match its rig_sha256 (edited by hand?)" in err, err


def test_sweep_refuses_a_calibration_from_another_rig_unless_forced(calibrated, tmp_path, capsys):
    c = calibrated("sim")
    point = _point(tmp_path)
    out = tmp_path / "sweep"
    args = ["sweep", str(point), "--settle", "0", "--rig", str(ROOT / "rigs" / "sim-can.toml"),
            "--out", str(out), "--calibration", str(c.cal)]
    err = _refused(capsys, args, out)
    assert "was fitted on rig 'sim', not on this one" in err and "seed 1 there, 3 here" in err
    assert main(args + ["--force-calibration"]) == 0
    capsys.readouterr()
    with RunLog(out / "runlog.sqlite") as log:
        assert "seed 1 there, 3 here" in log.events(1, "calibration_forced")[0]["message"]
