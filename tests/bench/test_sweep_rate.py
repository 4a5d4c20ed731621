"""``bench sweep SCENE --rate LIST``: a sweep scene at several scan rates on sim-serial, its
table, CSV and plot, the frame window against the rate, and what is refused before any run."""
from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_sweep_report import SIM_SERIAL, sweep_scene  # noqa: E402

from bench.cli import main
from bench.cli.sweep_rate import parse_rate, varied_scenes
from bench.errors import InputError
from bench.scene.config import load_rig, load_scene
from bench.scene.planner import make_plan
from bench.scene.sweep import plan_rows
from bench.store.runlog import RunLog

PNG = b"\x89PNG\r\n\x1a\n"


def test_rate_sweep_table_csv_and_plot(tmp_path, capsys):
    scene = sweep_scene(tmp_path / "s.toml")
    out = tmp_path / "runs"
    assert main(["sweep", str(scene), "--rate", "5,20", "--rig", str(SIM_SERIAL), "--out", str(out)]) == 0
    text = capsys.readouterr().out.splitlines()
    assert text[0].startswith("run 1: smallsweep, 15 frames") and text[1].startswith("run 2: smallsweep")
    assert text[2].split()[:9] == ["deg/s", "run", "scan", "s", "cross", "max", "cross", "rms", "along"]
    assert text[3].split()[:2] == ["5", "1"] and text[4].split()[:2] == ["20", "2"]
    assert text[-1] == f"table {out / 'sweep-rate-smallsweep.csv'}, plot {out / 'sweep-rate-smallsweep.png'}"
    with open(out / "sweep-rate-smallsweep.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["rate_deg_s"] for r in rows] == ["5.0", "20.0"]
    with RunLog(out / "runlog.sqlite") as log:
        assert [r["label"] for r in log.runs()] == ["sweep rate=5deg/s", "sweep rate=20deg/s"]
        for run_id, row, rate in ((1, rows[0], 5.0), (2, rows[1], 20.0)):
            frames = log.frames(run_id)
            # the logged row ran at the rate asked, and each window is one frame width's
            # crossing time at it (the scene does not fix frame.integration_s)
            # at the rate asked, as the E/W drive can run it (Zaber: 0.61 µsteps/s resolution)
            assert all(r["rate"] == pytest.approx(math.radians(rate), rel=1e-4)
                       for r in log.sweep_rows(run_id))
            assert all(f["settle_s"] == pytest.approx(1.0 / rate, rel=1e-9) for f in frames)
            # judged on the truth sensor's stream (the rig's ELCOMAT streams)
            for short, col in (("cross", "truth_cross_urad"), ("along", "truth_along_urad"),
                               ("smear", "truth_smear_urad")):
                vals = [abs(f[col]) for f in frames]
                assert float(row[f"{short}_max_urad"]) == pytest.approx(max(vals), rel=1e-12)
                assert float(row[f"{short}_rms_urad"]) == pytest.approx(
                    math.sqrt(sum(v * v for v in vals) / len(vals)), rel=1e-12)
    # the faster sweep is the shorter scan
    assert float(rows[1]["scan_time_s"]) < float(rows[0]["scan_time_s"])
    assert (out / "sweep-rate-smallsweep.png").read_bytes()[:8] == PNG


def test_a_fixed_integration_time_is_kept_at_every_rate(tmp_path):
    rig = load_rig(SIM_SERIAL)
    fixed = load_scene(sweep_scene(tmp_path / "f.toml", frame="integration_s = 0.03"))
    free = load_scene(sweep_scene(tmp_path / "g.toml"))
    for scene, width in ((fixed, lambda r: 0.03), (free, lambda r: 1.0 / r)):
        for rate, varied in zip((5.0, 20.0), varied_scenes(scene, [5.0, 20.0], rig)):
            assert varied.rate == pytest.approx(math.radians(rate))
            for row in plan_rows(make_plan(varied, rig)):
                assert {round(c - o, 12) for o, c in row.windows} == {round(width(rate), 12)}


def _refused(capsys, args, tmp_path) -> str:
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "runs" / "runlog.sqlite").exists()    # nothing ran
    return err


def test_rate_refusals_before_any_run(tmp_path, capsys):
    scene = str(sweep_scene(tmp_path / "s.toml"))
    base = ["--rig", str(SIM_SERIAL), "--out", str(tmp_path / "runs")]
    err = _refused(capsys, ["sweep", scene, "--rate", "5", "--settle", "0", *base], tmp_path)
    assert err == "bench: --rate: --rate and --settle are mutually exclusive: give one"
    err = _refused(capsys, ["sweep", scene, *base], tmp_path)
    assert "give --settle LIST (seconds) or --rate LIST" in err
    # a rate the E/W axis cannot do: the plan's refusal, before the first (feasible) rate runs
    err = _refused(capsys, ["sweep", scene, "--rate", "5,90", *base], tmp_path)
    assert err.startswith(f"bench: {scene}:scan.rate_deg_s: --rate 90: rate 90 optical deg/s needs the E/W axis")
    assert "above its max_speed" in err
    # a step-stare scene, named by its scan.pattern
    ss = tmp_path / "ss.toml"
    ss.write_text(sweep_scene(tmp_path / "nc.toml", crit="").read_text().replace('pattern = "sweep"\nrate_deg_s = 10.0\nsample_hz = 50\n',
                                                  'pattern = "serpentine"\n'))
    err = _refused(capsys, ["sweep", str(ss), "--rate", "5", *base], tmp_path)
    assert err.startswith(f"bench: {ss}:scan.pattern: --rate needs a continuous sweep")
    assert "'serpentine'" in err


def test_parse_rate():
    assert parse_rate("2, 5,10,20") == [2.0, 5.0, 10.0, 20.0]
    for bad, why in (("0", "above 0"), ("-1", "above 0"), ("101", "at most 100"), ("nan", "above 0"),
                     ("5,5", "distinct"), ("x", "not a rate")):
        with pytest.raises(InputError, match=why) as exc:
            parse_rate(bad)
        assert exc.value.where == "--rate"
