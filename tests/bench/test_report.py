"""Reports: summary.json, frames.csv, PNG plots, index.html; only what was asked is computed."""
from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_engine import run  # noqa: E402  (the engine double, in simulated time)

from bench.cli import main
from bench.errors import InputError
from bench.report import CSV_COLUMN_NAMES, PLOTS, parse_plots, read_frames_csv, write_report
from bench.store.runlog import FRAME_COLUMNS, RunLog

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def logged(tmp_path):
    res, frames, *_ = run(tmp_path, max_urad=1000.0)
    return tmp_path, res, frames


def test_report_files_and_numbers(logged):
    tmp, res, frames = logged
    out = tmp / "rep"
    with RunLog(tmp / "runlog.sqlite") as log:
        doc = write_report(log, res.run_id, out)
    saved = json.loads((out / "summary.json").read_text())
    assert saved["run"]["id"] == res.run_id and saved["run"]["status"] == "completed"
    assert saved["verdict"]["passed"] is True
    assert saved["verdict"]["checks"][0]["name"] == "max_urad"
    assert saved["summary"]["pointing_urad"]["max"] == pytest.approx(res.summary["pointing_urad"]["max"], rel=1e-12)
    assert saved["summary"]["source"] == "truth"
    # only what was asked: no p9973 criterion -> no percentile; a box scene -> no ground error
    assert "p9973" not in saved["summary"]["pointing_urad"]
    assert "ground_km" not in saved["summary"]
    assert saved["scene"]["region"] == "box"
    assert doc["files"] == {"summary": "summary.json", "frames": "frames.csv", "quiver": "quiver.png",
                            "time": "error_time.png", "histogram": "histogram.png", "trace": "trace.png"}
    assert saved["format"] == 3
    assert (out / "frames.csv").read_text().startswith("# scanbench frames.csv format 3: ")
    rows = read_frames_csv(out / "frames.csv")
    assert list(rows[0]) == list(CSV_COLUMN_NAMES)
    assert len(rows) == 15
    assert float(rows[3]["truth_err_urad"]) == frames[3]["truth_err_urad"]  # repr round-trips
    assert rows[0]["enc_ground_km"] == ""
    # every column name carries its unit (or is a name, a flag or a verdict)
    units = ("_rad", "_deg", "_urad", "_s", "_counts", "_steps", "_km", "_unitvec", "_utc")
    names = {"frame_id", "repeat", "idx", "kind", "verdict", "failed", "frame_role", "settle_ok"}
    bad = [n for n in CSV_COLUMN_NAMES if not (n in names or n.startswith("check_") or n.endswith(units))]
    assert bad == []
    # every logged value is in the CSV, under some column
    for r, f in zip(rows, frames):
        cells = set(r.values())
        for c in FRAME_COLUMNS:
            want = "" if f[c] is None else (repr(f[c]) if isinstance(f[c], float) else str(f[c]))
            assert want in cells, c
    for r, f in zip(rows, frames):
        assert float(r["target_ew_rad"]) == f["target_ew"]
        assert float(r["target_ew_deg"]) == pytest.approx(math.degrees(f["target_ew"]), rel=1e-14)
        assert float(r["enc_alpha_deg"]) == pytest.approx(math.degrees(f["enc_alpha"]), rel=1e-14)
        assert float(r["truth_ns_deg"]) == pytest.approx(math.degrees(f["truth_ns"]), rel=1e-14)
        assert int(r["enc_ew_counts"]) == f["enc_counts_ew"] and int(r["cmd_ns_steps"]) == f["cmd_steps_ns"]
        assert float(r["t_read_s"]) - float(r["t_start_s"]) == pytest.approx(float(r["frame_time_s"]))
        assert r["verdict"] == "pass" and r["check_max_urad"] == "pass"
        assert r["check_max_rotation_urad"] == "" == r["check_max_frame_time_s"]  # not set
    for name in ("quiver.png", "error_time.png", "histogram.png", "trace.png"):
        data = (out / name).read_bytes()
        assert data[:8] == PNG and len(data) > 5000, name
    page = (out / "index.html").read_text()
    assert page.count("<img ") == 4
    # each plot has a caption of one or two sentences saying what it shows
    caps = re.findall(r'<figure id="plot-(\w+)"><img [^>]*><figcaption>(.*?)</figcaption>', page)
    assert [k for k, _ in caps] == ["quiver", "time", "histogram", "trace"]
    for k, cap in caps:
        sentences = re.split(r"(?<=[.])\s+(?=[A-Z])", cap.strip())
        assert 1 <= len(sentences) <= 2 and all(len(x) > 30 for x in sentences), (k, cap)
        assert cap.endswith("."), k
    assert "PASS" in page and "max pointing error" in page


def test_report_of_aborted_run_fails_and_lists_events(tmp_path):
    def on_move(axis, n):
        if axis.name == "axis_ew" and n == 3:
            (tmp_path / "STOP").touch()

    from test_engine import DRig
    res, *_ = run(tmp_path, rig=DRig(hooks={"move": on_move}), max_urad=1000.0)
    with RunLog(tmp_path / "runlog.sqlite") as log:
        doc = write_report(log, res.run_id, tmp_path / "r", plots=("histogram",))
    assert doc["verdict"]["passed"] is False
    assert doc["verdict"]["reasons"][0].startswith("run aborted: stopped by STOP file")
    assert doc["events"] == {"baseline": 1, "abort": 1}
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == [
        "frames.csv", "histogram.png", "index.html", "summary.json"]
    assert "stopped by STOP file" in (tmp_path / "r" / "index.html").read_text()


def test_parse_plots():
    assert parse_plots(None) == PLOTS
    assert parse_plots("trace, quiver") == ("trace", "quiver")
    assert parse_plots("none") == ()
    with pytest.raises(InputError, match="unknown plot 'pie'; choose from quiver, time, histogram, trace"):
        parse_plots("quiver,pie")


def test_bench_report_command(logged, capsys):
    tmp, res, _ = logged
    code = main(["report", str(res.run_id), "--log", str(tmp / "runlog.sqlite"), "--plots", "trace"])
    out = capsys.readouterr().out
    assert code == 0
    assert out.strip() == f"run {res.run_id} (completed): PASS; report in {tmp / f'report-{res.run_id}' / 'index.html'}"
    assert (tmp / f"report-{res.run_id}" / "trace.png").read_bytes()[:8] == PNG
    assert not (tmp / f"report-{res.run_id}" / "quiver.png").exists()


def test_bench_report_bad_input_exits_2(logged, capsys):
    tmp, res, _ = logged
    assert main(["report", "99", "--log", str(tmp / "runlog.sqlite")]) == 2
    assert capsys.readouterr().err.strip() == f"bench: RUN: no run 99 in {tmp / 'runlog.sqlite'}"
    assert main(["report", "1", "--log", str(tmp / "nope.sqlite")]) == 2
    assert capsys.readouterr().err.strip() == f"bench: {tmp / 'nope.sqlite'}: no such run log"
    assert main(["report", "1", "--log", str(tmp / "runlog.sqlite"), "--plots", "pie"]) == 2
    assert "unknown plot 'pie'" in capsys.readouterr().err


def _calibrated_run(tmp_path):
    """A run of the box scene through ``[mirror] calibration = "cal.toml"`` (relative to the
    scene file) with a criterion it fails: max 0.5 µrad."""
    from test_engine import BOX, DRig
    from test_scene_calibration import GIMBAL, cal_text

    from bench.scene.config import load_scene
    from bench.run.engine import Engine, EngineOptions
    from bench.scene.planner import make_plan

    (tmp_path / "cal.toml").write_text(cal_text(GIMBAL))
    text = BOX.format(settle="", action="abort", max_urad=0.5).replace(
        'mode = "planar"', 'calibration = "cal.toml"')
    path = tmp_path / "box.toml"
    path.write_text(text)
    scene = load_scene(path)
    rig = DRig()
    with RunLog(tmp_path / "runlog.sqlite") as log:
        res = Engine(scene, make_plan(scene, rig.config), rig, log, scene_text=text,
                     rig_text="double", options=EngineOptions(control_dir=tmp_path)).run()
    assert (res.status, res.passed) == ("completed", False)
    return res


def test_report_judges_a_calibrated_scene_by_its_criteria(tmp_path):
    # the logged scene is read as if it were at its path: its relative calibration is found
    # (was: rebuilt in a temporary folder, the calibration missing, the criteria dropped and
    # a run the scan had failed reported as PASS with no criteria)
    res = _calibrated_run(tmp_path)
    with RunLog(tmp_path / "runlog.sqlite") as log:
        doc = write_report(log, res.run_id, tmp_path / "rep", plots=())
    assert doc["scene"]["mirror"] == "general"
    assert doc["verdict"]["passed"] is False
    assert [c["name"] for c in doc["verdict"]["checks"]] == ["max_urad"]
    assert doc["verdict"]["reasons"] == list(res.verdict.reasons)


def test_report_of_a_scene_that_no_longer_loads_does_not_pass(tmp_path):
    res = _calibrated_run(tmp_path)
    (tmp_path / "cal.toml").unlink()
    with RunLog(tmp_path / "runlog.sqlite") as log:
        doc = write_report(log, res.run_id, tmp_path / "rep", plots=())
    assert doc["scene"] is None and doc["verdict"]["passed"] is False
    (reason,) = doc["verdict"]["reasons"]
    assert reason.startswith("criteria not judged: the logged scene no longer loads (")
    assert f"{tmp_path / 'box.toml'}:mirror.calibration: no such file" in reason


def test_html_lists_500_events_and_says_how_many_more_are_in_the_log(logged):
    tmp, res, _ = logged
    with RunLog(tmp / "runlog.sqlite") as log:
        for i in range(600):
            log.event(res.run_id, "retry", f"retry number {i}")
        doc = write_report(log, res.run_id, tmp / "rep", plots=())
    page = (tmp / "rep" / "index.html").read_text()
    assert doc["events"] == {"baseline": 1, "retry": 600}
    assert "retry number 498" in page and "retry number 499" not in page  # baseline is first
    assert "... and 101 more events in the run log" in page


# -- frame verdicts, header, escaping --------------------------------------------------------

SPLIT = "40.0\nmax_rotation_urad = 60.0\nmax_frame_time_s = 0.15"  # some frames fail each


def _box_run(tmp_path, criteria=SPLIT, name="box", description=None, hooks=None, resume=None):
    """The engine tests' box scene (15 frames on the in-memory rig double) with ``criteria``
    (TOML lines after max_urad =) and a scene name/description."""
    from test_engine import BOX, DRig

    from bench.scene.config import load_scene
    from bench.run.engine import Engine, EngineOptions
    from bench.scene.planner import make_plan

    text = BOX.format(settle='[settle]\nkind = "dwell"\ndwell_s = 0.01', action="abort",
                      max_urad=criteria).replace('name = "box"', f"name = {json.dumps(name)}" + (
                          "" if description is None else f"\ndescription = {json.dumps(description)}"))
    text += '[output]\nstem = "box"\n'
    path = tmp_path / "box.toml"
    path.write_text(text)
    scene = load_scene(path)
    rig = DRig(hooks=hooks)
    with RunLog(tmp_path / "runlog.sqlite") as log:
        return Engine(scene, make_plan(scene, rig.config), rig, log, scene_text=text, rig_text="double",
                      options=EngineOptions(control_dir=tmp_path)).run(resume=resume)


def _expected(frames, limits):
    """Each frame's failed criteria, worked out here from the logged values."""
    out = {}
    for i, f in enumerate(frames):
        bad = []
        if abs(f["truth_err_urad"]) > limits["max_urad"]:
            bad.append("max_urad")
        if abs(f["rotation_err_urad"]) > limits["max_rotation_urad"]:
            bad.append("max_rotation_urad")
        if i > 0 and f["t_read"] - f["t_start"] > limits["max_frame_time_s"]:  # frame 0: a slew
            bad.append("max_frame_time_s")
        out[f"{f['repeat']}/{f['idx']}"] = bad
    return out


def test_frames_csv_and_page_say_which_frames_failed_and_why(tmp_path):
    res = _box_run(tmp_path)
    with RunLog(tmp_path / "runlog.sqlite") as log:
        frames = log.frames(res.run_id)
        doc = write_report(log, res.run_id, tmp_path / "rep", plots=())
    limits = {"max_urad": 40.0, "max_rotation_urad": 60.0, "max_frame_time_s": 0.15}
    want = _expected(frames, limits)
    failing = [k for k, v in want.items() if v]
    assert 0 < len(failing) < len(frames)  # the limits split the frames
    for name in limits:  # each criterion fails some frame and passes another
        assert 0 < sum(name in v for v in want.values()) < len(frames) - 1, name
    rows = read_frames_csv(tmp_path / "rep" / "frames.csv")
    for r in rows:
        bad = want[r["frame_id"]]
        assert r["verdict"] == ("fail" if bad else "pass")
        for name in limits:
            expect = "fail" if name in bad else "pass"
            if name == "max_frame_time_s" and r["frame_id"] == "0/0":
                expect = "n/a"
            assert r[f"check_{name}"] == expect, (r["frame_id"], name)
        assert r["failed"].count(">") == len(bad)
    assert rows[0]["frame_role"] == "slew" and {r["frame_role"] for r in rows[1:]} == {"step"}
    fv = doc["frame_verdicts"]
    assert (fv["failing"], fv["failing_ids"], fv["source"]) == (len(failing), failing[:10], "truth")
    assert fv["limits"] == limits
    # the run-level verdict fails on the same criteria the frames fail
    assert {c["name"] for c in doc["verdict"]["checks"] if not c["passed"]} == set(limits)
    page = (tmp_path / "rep" / "index.html").read_text()
    table = page[page.index('<table id="frame-verdicts">'):]
    table = table[:table.index("</table>")]
    assert table.count("<tr") == len(frames) + 1
    for k, bad in want.items():
        row = re.search(rf'<tr class="(bad|)" id="frame-{k}">(.*?)</tr>', table).groups()
        assert row[0] == ("bad" if bad else "")
        for name in bad:
            label = {"max_urad": "pointing error", "max_rotation_urad": "image-rotation error",
                     "max_frame_time_s": "time per frame"}[name]
            assert f"{label} " in row[1] and " &gt; " in row[1]
    assert f"{len(failing)} of {len(frames)} frames fail (repeat/index: {failing[0]}, " in page


def test_page_header_names_rig_mirror_times_versions_and_escapes_the_scene(tmp_path):
    evil = "<script>alert('x')</script>"
    res = _box_run(tmp_path, criteria="1000.0", name=f"box {evil}", description=f"desc {evil} & more")
    with RunLog(tmp_path / "runlog.sqlite") as log:
        log.event(res.run_id, "warning", f"a device said {evil}")
        doc = write_report(log, res.run_id, tmp_path / "rep", plots=("time",))
        run_row = log.run(res.run_id)
    page = (tmp_path / "rep" / "index.html").read_text()
    assert "<script" not in page
    assert "box &lt;script&gt;alert(&#x27;x&#x27;)&lt;/script&gt;" in page
    assert "desc &lt;script&gt;alert(&#x27;x&#x27;)&lt;/script&gt; &amp; more" in page
    assert "<title>Run 1 box &lt;script&gt;" in page and "a device said &lt;script&gt;" in page
    header = page[page.index('<table id="header">'):]
    header = header[:header.index("</table>")]
    from bench.report import utc
    for text in ("Rig", "double", "Mirror", "planar mirror", utc(run_row["start"]), utc(run_row["stop"]),
                 "numpy ", "scanbench ", "python "):
        assert text in header, text
    assert utc(run_row["start"]).endswith(" UTC") and doc["run"]["start_utc"] == utc(run_row["start"])
    assert doc["scene"]["description"] == f"desc {evil} & more"
    # the encoder curve is explained
    assert "Encoders vs target" in page and "backlash" in page and "mounting" in page


def test_a_long_run_lists_only_its_failing_frames_on_the_page(tmp_path, monkeypatch):
    import bench.report.page
    monkeypatch.setattr(bench.report.page, "MAX_HTML_FRAMES", 10)
    res = _box_run(tmp_path)
    with RunLog(tmp_path / "runlog.sqlite") as log:
        doc = write_report(log, res.run_id, tmp_path / "rep", plots=())
    page = (tmp_path / "rep" / "index.html").read_text()
    table = page[page.index('<table id="frame-verdicts">'):]
    ids = re.findall(r'<tr class="(\w*)" id="frame-([\d/]+)">', table[:table.index("</table>")])
    n = doc["frame_verdicts"]["failing"]
    assert 0 < n and [k for _, k in ids] == doc["frame_verdicts"]["failing_ids"][:10]
    assert {c for c, _ in ids} == {"bad"} and len(ids) == min(n, 10)
    assert "15 frames: only the failing ones are listed (at most 10); every frame is in frames.csv" in page
    assert len(read_frames_csv(tmp_path / "rep" / "frames.csv")) == 15


def test_header_names_the_calibration_file(tmp_path):
    res = _calibrated_run(tmp_path)
    with RunLog(tmp_path / "runlog.sqlite") as log:
        doc = write_report(log, res.run_id, tmp_path / "rep", plots=())
    page = (tmp_path / "rep" / "index.html").read_text()
    assert doc["scene"]["calibration"]["path"].endswith("cal.toml")
    assert re.search(r"<th scope=row>Mirror</th><td>calibration \S*cal\.toml \(sha256 [0-9a-f]{12}", page)


def test_statistics_table_has_readable_unique_rows(logged):
    tmp, res, _ = logged
    with RunLog(tmp / "runlog.sqlite") as log:
        write_report(log, res.run_id, tmp / "rep", plots=())
    page = (tmp / "rep" / "index.html").read_text()
    table = page[page.index('<table id="statistics">'):]
    names = re.findall(r"<th scope=row>(.*?)</th>", table[:table.index("</table>")])
    assert len(names) == len(set(names)) >= 5
    assert not any("_" in n for n in names)  # no summary keys
    assert names[0] == "Pointing error, truth sensor vs target (judged)"
    assert "Pointing error, encoders vs target (through the model)" in names


def test_bench_report_command_names_the_failing_frames(tmp_path, capsys):
    res = _box_run(tmp_path)
    with RunLog(tmp_path / "runlog.sqlite") as log:
        want = _expected(log.frames(res.run_id), {"max_urad": 40.0, "max_rotation_urad": 60.0,
                                                  "max_frame_time_s": 0.15})
    failing = [k for k, v in want.items() if v]
    assert main(["report", str(res.run_id), "--log", str(tmp_path / "runlog.sqlite"), "--plots", "none"]) == 0
    ids = ", ".join(failing[:10]) + (", ..." if len(failing) > 10 else "")
    assert capsys.readouterr().out.strip() == (
        f"run {res.run_id} (completed): FAIL; {len(failing)} of 15 frames fail (repeat/index: {ids}); "
        f"report in {tmp_path / f'report-{res.run_id}' / 'index.html'}")


def test_all_plots_of_a_run_whose_scene_no_longer_loads(tmp_path):
    res = _calibrated_run(tmp_path)
    (tmp_path / "cal.toml").unlink()
    with RunLog(tmp_path / "runlog.sqlite") as log:
        doc = write_report(log, res.run_id, tmp_path / "rep")
    assert sorted(doc["files"]) == ["frames", "histogram", "quiver", "summary", "time", "trace"]
    page = (tmp_path / "rep" / "index.html").read_text()
    assert "unknown (the logged scene no longer loads)" in page
    assert "its per-frame criteria are unknown and no frame is judged" in page
    assert doc["frame_verdicts"]["failing"] == 0 and doc["verdict"]["passed"] is False


def test_read_frames_csv_refuses_another_format(tmp_path):
    (tmp_path / "old.csv").write_text("repeat,idx\n0,1\n")
    with pytest.raises(InputError, match=r"not a format-3 frames.csv \(no format line\)"):
        read_frames_csv(tmp_path / "old.csv")
    for other in (2, 4):   # format 2 lacks the sweep columns
        (tmp_path / "new.csv").write_text(f"# scanbench frames.csv format {other}: ...\nrepeat\n")
        with pytest.raises(InputError, match=rf"\(format {other}\)"):
            read_frames_csv(tmp_path / "new.csv")
