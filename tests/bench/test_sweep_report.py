"""The report of a continuous sweep (a small sweep scene on the sim-serial rig): the per-row
plot from the logged streams, the Sweep section of the page, frames.csv's window columns and
summary.json's sweep sections."""
from __future__ import annotations

import json
import math
from pathlib import Path

import matplotlib
import pytest

from bench.analysis import sweep as sw
from bench.cli import main
from bench.report import collect, read_frames_csv, write_report
from bench.report.sweeps import figure_sweep, row_tracks
from bench.store.runlog import RunLog

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SIM_SERIAL = ROOT / "rigs" / "sim-serial.toml"
PNG = b"\x89PNG\r\n\x1a\n"
FIGS = ("along", "cross", "smear")


def sweep_scene(path: Path, *, rate=10.0, crit="max_cross_scan_urad = 250.0\nmax_along_scan_urad = 200.0\n"
                "max_smear_urad = 80.0\n", frame="", name="smallsweep") -> Path:
    path.write_text(
        f'name = "{name}"\n[mirror]\nmode = "planar"\n[region]\nkind = "box"\new_min_deg = -2\n'
        'ew_max_deg = 2\nns_min_deg = 1\nns_max_deg = 3\n[frame]\new_deg = 1\nns_deg = 1\n'
        f'overlap = 0.1\n{frame}\n[scan]\npattern = "sweep"\nrate_deg_s = {rate}\nsample_hz = 50\n'
        '[settle]\nkind = "encoder"\ncounts = 20\ndwell_s = 0.005\ntimeout_s = 0.5\n'
        f'[criteria]\nmax_urad = 250.0\n{crit}[output]\nstem = "{name}"\n')
    return path


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """One sweep run on sim-serial and its report: (folder, log path, run id, summary doc)."""
    tmp = tmp_path_factory.mktemp("sweeprep")
    scene = sweep_scene(tmp / "s.toml")
    assert main(["scan", str(scene), "--rig", str(SIM_SERIAL), "--out", str(tmp)]) == 0
    with RunLog(tmp / "runlog.sqlite") as log:
        doc = write_report(log, 1, tmp / "rep")
    return tmp, tmp / "runlog.sqlite", 1, doc


def test_report_of_a_sweep_has_its_plot_and_sweep_section(swept):
    tmp, _log, _run, doc = swept
    rep = tmp / "rep"
    assert doc["files"]["sweep"] == "sweep_rows.png"
    assert (rep / "sweep_rows.png").read_bytes()[:8] == PNG
    # the rate as the E/W drive ran it (its speed resolution: Zaber's 0.61 µsteps/s)
    assert doc["sweep"] == {"rate_deg_s": pytest.approx(10.0, rel=1e-4), "sample_hz": 50.0,
                            "window_s": pytest.approx(0.1, rel=1e-4), "window_fixed": False, "rows": 3}
    page = (rep / "index.html").read_text()
    assert "<h2>Sweep</h2>" in page and 'id="sweep-statistics"' in page
    assert "10 optical deg/s" in page and "50 Hz" in page and "100 ms" in page
    assert 'id="plot-sweep"' in page and "turnaround" in page


def test_summary_json_carries_the_sweep_sections(swept):
    tmp, log_path, run_id, _doc = swept
    saved = json.loads((tmp / "rep" / "summary.json").read_text())
    assert saved["format"] == 3
    with RunLog(log_path) as log:
        frames = log.frames(run_id)
    assert saved["summary"]["sweep_source"] == "truth"     # the ELCOMAT streams along the rows
    for section, col in (("cross_scan_urad", "truth_cross_urad"), ("along_scan_urad", "truth_along_urad"),
                         ("smear_urad", "truth_smear_urad")):
        vals = [f[col] for f in frames]
        st = saved["summary"][section]
        assert st["n"] == len(frames) == 15
        assert st["max"] == pytest.approx(max(abs(v) for v in vals), rel=1e-12)
        assert st["rms"] == pytest.approx(math.sqrt(sum(v * v for v in vals) / len(vals)), rel=1e-12)


def test_frames_csv_round_trips_the_window_columns(swept):
    tmp, log_path, run_id, _doc = swept
    rows = read_frames_csv(tmp / "rep" / "frames.csv")
    with RunLog(log_path) as log:
        frames = log.frames(run_id)
    assert len(rows) == len(frames)
    for r, f in zip(rows, frames):
        for n in FIGS:
            assert float(r[f"enc_{n}_urad"]) == f[f"enc_{n}_urad"]   # repr: exact
            assert float(r[f"truth_{n}_urad"]) == f[f"truth_{n}_urad"]
    assert (tmp / "rep" / "frames.csv").read_text().startswith("# scanbench frames.csv format 3: ")


def test_tracks_recomputed_from_the_log_give_the_engines_window_figures(swept):
    _tmp, log_path, run_id, _doc = swept
    with RunLog(log_path, readonly=True) as log:
        data = collect(log, run_id)
    rows = row_tracks(data)
    assert [(rt.row.repeat, rt.row.row) for rt in rows] == [(0, 0), (0, 1), (0, 2)]
    assert [rt.row.direction for rt in rows] == [1, -1, 1]
    by_ns = {round(f["target_ns"], 12): [] for f in data.frames}
    for f in data.frames:
        by_ns[round(f["target_ns"], 12)].append(f)
    for rt in rows:
        mine = by_ns[round(rt.row.ns, 12)]
        assert len(rt.windows) == len(mine) == 5
        # the truth as the row's line saw it (sw.row_truth): from the first window's open to
        # the last one's close; the log keeps the stream as it came, past both
        t0 = rt.row.t_row0
        raw = (rt.truth.t, rt.truth.ew, rt.truth.ns)
        first, last = t0 + min(o for o, _ in rt.windows), t0 + max(c for _, c in rt.windows)
        seen = sw.truth_track(rt.row, t0, *sw.row_truth(raw, first, last, rt.enc))
        assert raw[0][0] < first and raw[0][-1] > last
        for (o, c), f in zip(rt.windows, mine):
            figs = sw.window_figures(rt.enc, t0 + o, t0 + c)
            tfigs = sw.window_figures(seen, t0 + o, t0 + c)
            for n in FIGS:
                assert figs[f"{n}_urad"] == pytest.approx(f[f"enc_{n}_urad"], rel=1e-9, abs=1e-9)
                assert tfigs[f"{n}_urad"] == pytest.approx(f[f"truth_{n}_urad"], rel=1e-9, abs=1e-9)
        # the run-up (and the turnaround before it) lies before the row's start
        assert rt.span[0] < 0.0 < rt.end_s <= rt.span[1] + 1e-9


def test_the_sweep_plot_has_two_panels_per_row_with_windows_turnarounds_and_limits(swept):
    _tmp, log_path, run_id, _doc = swept
    with RunLog(log_path, readonly=True) as log:
        data = collect(log, run_id)
    fig, cap = figure_sweep(plt, data)
    try:
        gids = [ax.get_gid() for ax in fig.axes]
        assert gids == [f"row:0/{r}:{c}" for r in range(3) for c in ("cross", "along")]
        for ax in fig.axes:
            patches = [p.get_gid() for p in ax.patches]
            assert patches.count("window") == 5
            assert patches.count("turnaround") == 2      # before the row's start, after its end
            marks = [ln for ln in ax.lines if ln.get_gid() == "turnaround-mark"]
            assert sorted(ln.get_xdata()[0] for ln in marks)[0] == 0.0 and len(marks) == 2
            track = next(ln for ln in ax.lines if ln.get_gid() == "track:encoders")
            assert len(track.get_xdata()) > 20
            limit = "max_cross_scan_urad" if ax.get_gid().endswith("cross") else "max_along_scan_urad"
            drawn = sorted(ln.get_ydata()[0] for ln in ax.lines if ln.get_gid() == f"limit:{limit}")
            noted = ax.title.get_gid() == f"off-scale:{limit}" and "off the scale" in ax.get_title()
            assert (drawn == ([-250.0, 250.0] if "cross" in limit else [-60.0, 60.0])) != bool(noted)
            assert "µrad" in ax.get_ylabel()
        # row 0's cross-scan error (~75 µrad) puts its limit on the scale
        assert [ln.get_gid() for ln in fig.axes[0].lines].count("limit:max_cross_scan_urad") == 2
        assert fig.axes[-1].get_xlabel().startswith("time from the row's start (s")
        assert fig.legends and "turnaround" in cap and "frame windows" in cap
    finally:
        plt.close(fig)


def test_a_step_stare_run_draws_no_sweep_plot(tmp_path):
    scene = sweep_scene(tmp_path / "s.toml", crit="").read_text()
    scene = scene.replace('pattern = "sweep"\nrate_deg_s = 10.0\nsample_hz = 50\n', 'pattern = "serpentine"\n')
    assert 'pattern = "serpentine"' in scene and "rate_deg_s" not in scene
    (tmp_path / "ss.toml").write_text(scene.replace("ew_max_deg = 2", "ew_max_deg = 0")
                                      .replace("ns_min_deg = 1", "ns_min_deg = 2"))
    assert main(["scan", str(tmp_path / "ss.toml"), "--out", str(tmp_path)]) == 0
    with RunLog(tmp_path / "runlog.sqlite") as log:
        doc = write_report(log, 1, tmp_path / "rep", plots=("sweep", "time"))
    assert "sweep" not in doc["files"] and doc["sweep"] is None
    assert not (tmp_path / "rep" / "sweep_rows.png").exists()
    assert "<h2>Sweep</h2>" not in (tmp_path / "rep" / "index.html").read_text()


def test_a_truth_sensor_that_read_only_the_space_looks_leaves_the_sweep_on_the_encoders():
    # a sweep with space looks on a rig whose truth sensor does not stream: the space looks
    # have truth errors (the run is judged on the truth sensor), the rows' windows only the
    # encoders' figures, which the sweep statistics and frame checks must then use
    from types import SimpleNamespace

    from bench.analysis.compare import summarize
    from bench.analysis.verdict import judge_frames

    look = {"repeat": 0, "idx": 0, "kind": "space", "truth_err_urad": 5.0, "enc_err_urad": 6.0}
    rows = [{"repeat": 0, "idx": i, "kind": "image", "enc_err_urad": 10.0, "enc_cross_urad": c,
             "enc_along_urad": -a, "enc_smear_urad": 3.0} for i, (c, a) in enumerate(((40.0, 2.0), (90.0, 7.0)), 1)]
    s = summarize([look, *rows])
    assert s["source"] == "truth" and s["sweep_source"] == "encoder"
    assert s["cross_scan_urad"]["n"] == 2 and s["cross_scan_urad"]["max"] == 90.0
    assert s["along_scan_urad"]["max"] == 7.0
    crit = SimpleNamespace(max_cross_scan_urad=50.0)
    fv = judge_frames([look, *rows], crit)
    assert [fv.frames[i].check("max_cross_scan_urad").result for i in range(3)] == ["n/a", "pass", "fail"]
    # with the truth sensor's figures in the windows, those are judged
    rows[1]["truth_cross_urad"] = 20.0
    assert summarize([look, *rows])["sweep_source"] == "truth"
    assert judge_frames([look, *rows], crit).frames[2].check("max_cross_scan_urad").result == "pass"
