"""`bench sweep --calibration FILE` sweeps with the calibrated gimbal (without it the rig's
misalignments, ~100 µrad on the simulated rig, hide what settling changes)."""
from pathlib import Path

from bench.cli import main
from bench.store.runlog import RunLog

ROOT = Path(__file__).resolve().parents[2]


def test_sweep_with_a_calibration_scans_with_the_calibrated_gimbal(tmp_path, capsys):
    runs = tmp_path / "runs"
    grid = tmp_path / "grid.toml"
    grid.write_text((ROOT / "scenes" / "calibration_grid.toml").read_text())
    assert main(["scan", str(grid), "--out", str(runs)]) == 0
    cal = tmp_path / "cal.toml"
    assert main(["calibrate", "1", "--log", str(runs / "runlog.sqlite"), "--out", str(cal)]) == 0
    capsys.readouterr()
    point = tmp_path / "point.toml"
    point.write_text((ROOT / "scenes" / "point.toml").read_text().replace("repeats = 20", "repeats = 3"))
    out = tmp_path / "sweep"
    assert main(["sweep", str(point), "--settle", "0,0.05", "--out", str(out)]) == 0
    assert main(["sweep", str(point), "--settle", "0,0.05", "--out", str(out),
                 "--calibration", str(cal)]) == 0
    with RunLog(out / "runlog.sqlite") as log:
        rms = {}
        for rid in (1, 2, 3, 4):
            text = log.run(rid)["scene_text"]
            frames = log.frames(rid)
            assert len(frames) == 3
            rms[rid] = max(f["truth_err_urad"] for f in frames)
            assert (f"# mirror: calibration {cal}" in text) == (rid > 2), text[-200:]
    # nominal gimbal: ~110 µrad of misalignment; calibrated: the backlash floor (~25 µrad)
    assert min(rms[1], rms[2]) > 60.0
    assert max(rms[3], rms[4]) < 40.0


def test_sweep_with_a_missing_calibration_is_bad_input(tmp_path, capsys):
    code = main(["sweep", str(ROOT / "scenes" / "point.toml"), "--settle", "0",
                 "--out", str(tmp_path / "o"), "--calibration", str(tmp_path / "nope.toml")])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "nope.toml" in err
    assert not (tmp_path / "o" / "runlog.sqlite").exists()
