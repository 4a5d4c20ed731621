"""The report's plots, tested on their matplotlib artists: limit lines at the criteria's
values, legends clear of the data, resume marks at the scan time the run carried on, the
trace's magnified errors, units and region outline."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_report import SPLIT, _box_run  # noqa: E402

from bench.report import collect
from bench.report.plots import figure_histogram, figure_time, figure_trace
from bench.store.runlog import RunLog

plt = pytest.importorskip("matplotlib.pyplot")


@pytest.fixture
def resumed(tmp_path):
    """The box scene with split criteria, stopped after 9 frames and resumed."""
    def on_move(axis, n):
        if axis.name == "axis_ew" and n == 9:
            (tmp_path / "STOP").touch()

    first = _box_run(tmp_path, criteria=SPLIT + "\nrms_urad = 35.0", hooks={"move": on_move})
    assert first.status == "aborted"
    (tmp_path / "STOP").unlink()
    res = _box_run(tmp_path, criteria=SPLIT + "\nrms_urad = 35.0", resume=first.run_id)
    assert res.status == "completed" and res.frames_logged == 15
    with RunLog(tmp_path / "runlog.sqlite") as log:
        data = collect(log, res.run_id)
    yield data
    plt.close("all")


def _by_gid(ax, gid):
    return [a for a in ax.get_children() if a.get_gid() == gid]


def _legend_clear_of_data(fig, ax):
    fig.canvas.draw()
    box = ax.get_legend().get_window_extent()
    assert not box.overlaps(ax.get_window_extent())  # outside the axes altogether
    for line in ax.get_lines():
        xy = ax.transData.transform(np.column_stack(line.get_data()).astype(float))
        xy = xy[np.isfinite(xy).all(axis=1)]
        inside = ((xy[:, 0] >= box.x0) & (xy[:, 0] <= box.x1) & (xy[:, 1] >= box.y0) & (xy[:, 1] <= box.y1))
        assert not inside.any(), line.get_label()


def test_time_plot_limits_resume_marks_and_failing_frames(resumed):
    data = resumed
    fig, cap = figure_time(plt, data)
    ax = fig.axes[0]
    (limit,) = _by_gid(ax, "limit:max_urad")
    assert set(limit.get_ydata()) == {40.0}
    (rms,) = _by_gid(ax, "limit:rms_urad")
    assert set(rms.get_ydata()) == {35.0} and rms.get_linestyle() == "--"
    assert ax.get_ylim()[1] > 40.0
    # the resume: at the scan time after the 9 frames logged before it
    frames = data.frames
    t9 = sum(f["t_read"] - f["t_start"] for f in frames[:9])
    (mark,) = _by_gid(ax, "resume")
    assert list(mark.get_xdata()) == pytest.approx([t9, t9], rel=1e-12)
    assert "resumed" in cap
    from bench.report.page import page_html
    assert "15 of 15 logged; resumed before frame 0/9<" in page_html(
        {"run": data.run | {"start_utc": "s", "stop_utc": "t"}, "summary": data.summary,
         "verdict": data.verdict.to_dict()}, data, {}, {})
    # the frames over max_urad are ringed, at their judged error
    (ring,) = _by_gid(ax, "failing-frames")
    bad = [f["truth_err_urad"] for f in frames if f["truth_err_urad"] > 40.0]
    assert 0 < len(bad) < len(frames)
    assert sorted(ring.get_ydata()) == sorted(bad)
    assert ax.get_ylabel() == "pointing error (µrad)"
    # the other per-frame criteria, each against its own quantity, with its limit
    _, ax_rot, ax_t = fig.axes
    assert ax_t.get_xlabel().startswith("scan time (s") and ax_t.get_ylabel() == "frame time (s)"
    (rl,) = _by_gid(ax_rot, "limit:max_rotation_urad")
    assert set(rl.get_ydata()) == {60.0}
    (ring,) = _by_gid(ax_rot, "failing:max_rotation_urad")
    assert sorted(ring.get_ydata()) == sorted(abs(f["rotation_err_urad"]) for f in frames
                                              if abs(f["rotation_err_urad"]) > 60.0)
    (tl,) = _by_gid(ax_t, "limit:max_frame_time_s")
    assert set(tl.get_ydata()) == {0.15}
    times = [f["t_read"] - f["t_start"] for f in frames]
    (slews,) = _by_gid(ax_t, "times:slews")  # the first frame and the first after the resume
    assert list(slews.get_ydata()) == pytest.approx([times[0], times[9]])
    (ring,) = _by_gid(ax_t, "failing:max_frame_time_s")
    assert sorted(ring.get_ydata()) == pytest.approx(sorted(
        x for i, x in enumerate(times) if i not in (0, 9) and x > 0.15))
    for a in fig.axes:
        (mark,) = _by_gid(a, "resume")
        assert list(mark.get_xdata()) == pytest.approx([t9, t9], rel=1e-12)
        _legend_clear_of_data(fig, a)


def test_histogram_limits_and_legend(resumed):
    fig, cap = figure_histogram(plt, resumed)
    ax = fig.axes[0]
    (limit,) = _by_gid(ax, "limit:max_urad")
    assert set(limit.get_xdata()) == {40.0}
    (stat,) = _by_gid(ax, "stat:max")
    assert list(stat.get_xdata()) == pytest.approx([max(f["truth_err_urad"] for f in resumed.frames)] * 2)
    _legend_clear_of_data(fig, ax)
    fig.canvas.draw()
    box = ax.get_legend().get_window_extent()
    for patch in ax.patches:  # the bars too
        assert not box.overlaps(patch.get_window_extent())
    assert "limits in red" in cap


def test_a_limit_far_beyond_the_data_is_noted_not_drawn(resumed):
    data = resumed
    import dataclasses
    data.scene = dataclasses.replace(data.scene, criteria=dataclasses.replace(data.scene.criteria,
                                                                              max_urad=1e5))
    fig, cap = figure_time(plt, data)
    ax = fig.axes[0]
    assert _by_gid(ax, "limit:max_urad") == []
    (note,) = _by_gid(ax, "off-scale-limits")
    assert "max_urad limit 100000 µrad: off the scale" in note.get_text()
    assert ax.get_ylim()[1] < 1000.0


def test_trace_magnifies_errors_at_its_stated_scale_and_draws_the_box(resumed):
    data = resumed
    fig, cap = figure_trace(plt, data)
    ax = fig.axes[0]
    assert ax.get_xlabel() == "E/W scan angle (deg)" and ax.get_ylabel() == "N/S scan angle (deg)"
    (enc,) = _by_gid(ax, "pos:enc")
    (truth,) = _by_gid(ax, "pos:truth")
    scale = float(enc.get_label().rsplit("×", 1)[1])
    assert f"×{scale:g}" in ax.get_title() and f"{scale:g} times" in cap
    frames = data.frames
    for line, pre in ((enc, "enc_err"), (truth, "truth_err")):
        x = [math.degrees(f["target_ew"] + scale * f[f"{pre}_ew_urad"] * 1e-6) for f in frames]
        y = [math.degrees(f["target_ns"] + scale * f[f"{pre}_ns_urad"] * 1e-6) for f in frames]
        assert np.allclose(line.get_xdata(), x, rtol=0, atol=1e-12)
        assert np.allclose(line.get_ydata(), y, rtol=0, atol=1e-12)
    # the largest error is drawn at about a third of a 1 deg frame: visible, not off the frame
    worst = max(math.hypot(f["truth_err_ew_urad"], f["truth_err_ns_urad"]) for f in frames)
    assert 0.05 < math.degrees(scale * worst * 1e-6) < 0.4
    (box,) = _by_gid(ax, "outline:box")
    assert (min(box.get_xdata()), max(box.get_xdata())) == (pytest.approx(-2.0), pytest.approx(2.0))
    assert (min(box.get_ydata()), max(box.get_ydata())) == (pytest.approx(-1.0), pytest.approx(1.0))
    _legend_clear_of_data(fig, ax)


def test_trace_of_a_full_disk_scene_draws_the_earth_limb(resumed):
    import dataclasses

    from bench.scene.config import load_scene
    data = dataclasses.replace(resumed, scene=load_scene(Path(__file__).parents[2] / "scenes" / "full_disk.toml"))
    fig, cap = figure_trace(plt, data)
    (limb,) = _by_gid(fig.axes[0], "outline:earth")
    r = np.hypot(limb.get_xdata(), limb.get_ydata())
    assert 8.6 < r.min() and r.max() < 8.8  # the Earth's limb from GEO: 8.7 deg off nadir
    assert "Earth's limb" in cap
