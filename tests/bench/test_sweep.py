"""`bench sweep`: one run per settle time on the simulated rig, table + CSV + PNG."""
from __future__ import annotations

import csv

import pytest

from bench.cli import main
from bench.cli.sweep import parse_settle
from bench.errors import InputError
from bench.scene.buscost import BusCost
from bench.scene.config import load_rig
from bench.store.runlog import RunLog

BOX = """
name = "sweepbox"
[region]
kind = "box"
ew_min_deg = -1.0
ew_max_deg = 1.0
ns_min_deg = -1.0
ns_max_deg = 1.0
[frame]
ew_deg = 1.0
ns_deg = 1.0
[settle]
kind = "encoder"
counts = 10
timeout_s = 0.5
[lost_steps]
threshold_counts = 400
[criteria]
max_urad = 10000.0
"""


def test_sweep_runs_each_settle_time(tmp_path, capsys):
    scene = tmp_path / "sweepbox.toml"
    scene.write_text(BOX)
    out = tmp_path / "runs"
    assert main(["sweep", str(scene), "--settle", "0,0.05", "--out", str(out)]) == 0
    text = capsys.readouterr().out.splitlines()
    assert text[0].startswith("run 1: sweepbox, 9 frames") and text[1].startswith("run 2: sweepbox")
    assert text[2].split() == ["settle", "s", "run", "scan", "s", "max", "µrad", "rms", "µrad", "p99.73", "status"]
    assert text[3].split()[:2] == ["0", "1"] and text[4].split()[:2] == ["0.05", "2"]
    assert text[-1] == f"table {out / 'sweep-sweepbox.csv'}, plot {out / 'sweep-sweepbox.png'}"
    with open(out / "sweep-sweepbox.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["settle_s"] for r in rows] == ["0.0", "0.05"]
    t0, t1 = float(rows[0]["scan_time_s"]), float(rows[1]["scan_time_s"])
    # same plan, a 50 ms dwell on each of 9 frames (the sweep replaces the encoder rule)
    assert t1 - t0 == pytest.approx(9 * 0.05, abs=9 * 0.003)
    assert all(float(r["max_urad"]) > 0 for r in rows)
    assert (out / "sweep-sweepbox.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with RunLog(out / "runlog.sqlite") as log:
        assert [r["label"] for r in log.runs()] == ["sweep settle=0s", "sweep settle=0.05s"]
        # a frame's settle_s runs to its truth reading: the dwell, then the paired read (two
        # Modbus TCP reads, 1 ms link latency each on the plant clock since the fakes charge
        # the wire; the ELCOMAT's command sent when the E/W encoder acts, half its read's
        # latency into it, 1.5 ms, and its command and answer on its own line, 9600 baud:
        # 24-29 bytes, 23-31 ms), each exactly as the estimate's BusCost counts them
        cost = BusCost(load_rig(None))
        assert cost.encoder_read() == pytest.approx(2e-3)
        assert cost.truth_start_at() == pytest.approx(1.5e-3)
        for f in log.frames(2):
            assert f["settle_s"] == pytest.approx(
                0.05 + 1.5e-3 + cost.truth_read(f["truth_ew"], f["truth_ns"]), abs=1e-9)
            assert f["settle_s"] == pytest.approx(
                0.05 + cost.paired_read(f["truth_ew"], f["truth_ns"]), abs=1e-9)
            assert 0.05 + 0.0015 + 0.02 < f["settle_s"] < 0.05 + 0.0015 + 0.032, f["settle_s"]
        assert log.samples(2) == []  # a dwell takes no settle samples


def test_parse_settle():
    assert parse_settle("0, 0.05,0.2") == [0.0, 0.05, 0.2]
    for bad, msg in (("0,x", "not a number of seconds: 'x'"), ("-1", "between 0 and 60 s"),
                     ("0,0", "distinct"), ("nan", "between 0 and 60 s")):
        with pytest.raises(InputError, match=msg):
            parse_settle(bad)


def test_sweep_bad_input_exits_2(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text(BOX)
    assert main(["sweep", str(scene), "--settle", "0,fast", "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err == "bench: --settle: not a number of seconds: 'fast' (expected e.g. 0,0.05,0.1)\n"
    # neither --settle nor --rate: one line naming both, exit 2
    assert main(["sweep", str(scene)]) == 2
    assert capsys.readouterr().err == ("bench: bench sweep: give --settle LIST (seconds) or --rate "
                                       "LIST (optical deg/s)\n")


def test_sweep_stopped_before_its_first_frame_exits_130_without_a_traceback(tmp_path, capsys,
                                                                            monkeypatch):
    # was: the plot of a run with no frames (scan time None) raised TypeError in matplotlib
    scene = tmp_path / "sweepbox.toml"
    scene.write_text(BOX)
    out = tmp_path / "runs"
    from bench.run.engine import Engine

    real = Engine._prepare

    def home_then_stop(self, **kw):  # the operator stops it while it homes
        real(self, **kw)
        (out / "STOP").touch()

    monkeypatch.setattr(Engine, "_prepare", home_then_stop)
    assert main(["sweep", str(scene), "--settle", "0,0.05", "--out", str(out)]) == 130
    text = capsys.readouterr().out.splitlines()
    assert text[2].split() == ["0", "1", "n/a", "n/a", "n/a", "n/a", "aborted", "(criteria", "fail)"]
    assert len(text) == 4 and text[-1].startswith("table ")  # the sweep stopped at its first run
    with open(out / "sweep-sweepbox.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [(r["run"], r["status"], r["frames"], r["max_urad"]) for r in rows] == [("1", "aborted", "0", "")]
    assert (out / "sweep-sweepbox.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_storage_fault_in_a_sweep_run_stops_the_sweep_with_exit_4(tmp_path, capsys, monkeypatch):
    """A run that hit a storage fault (exit 4) ends the sweep with 4, not 0 (was: 0 whenever
    the last run's status read 'completed')."""
    import dataclasses

    import bench.run.session
    from bench.run.result import Cause

    real = bench.run.session.run_scene
    calls = []

    def storage_faulted(*a, **kw):
        res = real(*a, **kw)
        calls.append(res.run_id)
        return dataclasses.replace(res, cause=Cause.STORAGE)

    monkeypatch.setattr(bench.run.session, "run_scene", storage_faulted)
    scene = tmp_path / "sweepbox.toml"
    scene.write_text(BOX)
    assert main(["sweep", str(scene), "--settle", "0,0.05", "--out", str(tmp_path / "runs")]) == 4
    assert calls == [1]  # the second settle time was not run


def test_a_sweep_table_that_cannot_be_written_is_a_storage_fault(tmp_path, capsys, monkeypatch):
    import bench.cli.sweep as sweep_cmd

    def full(*a, **kw):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(sweep_cmd, "write_outputs", full)
    scene = tmp_path / "sweepbox.toml"
    scene.write_text(BOX)
    assert main(["sweep", str(scene), "--settle", "0", "--out", str(tmp_path / "runs")]) == 4
    line = capsys.readouterr().err.splitlines()[-1]  # after the run's progress lines
    assert line == (f"bench: storage fault: {tmp_path / 'runs'}: No space left on device "
                    f"(writing the sweep's table and plot)")
