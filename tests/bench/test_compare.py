"""Comparison (LOS, pointing, ground, rotation errors), statistics and verdicts."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bench import model
from bench.analysis.compare import (compare_frame, ground_error_km, haversine_km,
                           los_from_angles, stats, summarize, earth_point)
from bench.scene.config import Criteria
from bench.analysis.verdict import judge, needed_statistics

DEG = math.pi / 180


def _frame(mirror, ew, ns, d_beta=0.0, d_alpha=0.0, truth=None, sub_lon=None):
    beta, alpha = mirror.inverse(ew, ns)
    beta, alpha = float(beta), float(alpha)
    return compare_frame(mirror, target_ew=ew, target_ns=ns, cmd_beta=beta, cmd_alpha=alpha,
                         enc_beta=beta + d_beta, enc_alpha=alpha + d_alpha, truth=truth,
                         sub_lon=sub_lon)


def test_los_from_angles_conventions():
    np.testing.assert_allclose(los_from_angles(0.0, 0.0), [0.0, -1.0, 0.0], atol=1e-15)
    s = los_from_angles(0.1, -0.2)
    assert math.atan2(s[0], -s[1]) == pytest.approx(0.1, abs=1e-15)
    assert math.atan2(s[2], -s[1]) == pytest.approx(-0.2, abs=1e-15)


@pytest.mark.parametrize("mode", ["planar", "y45", "x45"])
def test_encoder_at_the_commanded_pose_has_no_error(mode):
    m = model.Mirror.named(mode)
    r = _frame(m, 3 * DEG, -2 * DEG)
    assert r["enc_err_urad"] < 1e-6
    assert abs(r["rotation_err_urad"]) < 1e-6
    assert "truth_err_urad" not in r and "enc_ground_km" not in r


def test_x45_beta_error_is_a_pure_ns_error_of_the_same_size():
    # x45: β turns the mirror about the incoming beam, so the LOS turns by exactly δβ about it
    m = model.Mirror.x45()
    r = _frame(m, 0.0, -10.5 * DEG, d_beta=10e-6)
    assert r["enc_err_urad"] == pytest.approx(10.0, rel=1e-6)
    assert abs(r["enc_err_ns_urad"]) == pytest.approx(10.0, rel=1e-3)
    assert abs(r["enc_err_ew_urad"]) < 1e-3
    assert 1.0 < abs(r["rotation_err_urad"]) < 20.0  # the image turns too


def test_truth_error_components():
    m = model.Mirror.planar()
    ew, ns = 1 * DEG, 2 * DEG
    r = _frame(m, ew, ns, truth=(ew + 5e-6, ns - 3e-6))
    assert r["truth_err_ew_urad"] == pytest.approx(5.0, rel=1e-6)
    assert r["truth_err_ns_urad"] == pytest.approx(-3.0, rel=1e-6)
    assert r["truth_err_urad"] == pytest.approx(math.hypot(5, 3), rel=2e-3)
    assert (r["truth_ew"], r["truth_ns"]) == (ew + 5e-6, ns - 3e-6)


def test_ground_error_at_nadir_is_range_times_angle():
    sub = 104.7 * DEG
    m = model.Mirror.planar()
    r = _frame(m, 0.0, 0.0, truth=(1e-6, 0.0), sub_lon=sub)
    # 1 µrad at the sub-satellite point: (42164 - 6378.137) km x 1e-6 = 35.79 m
    assert r["truth_ground_km"] == pytest.approx(0.035786, rel=2e-3)
    assert r["enc_ground_km"] == pytest.approx(0.0, abs=1e-9)


def test_ground_error_against_pyproj_geodesic():
    pyproj = pytest.importorskip("pyproj")
    sub = -75.0 * DEG
    a = los_from_angles(3 * DEG, 5 * DEG)
    b = los_from_angles(3 * DEG + 20e-6, 5 * DEG - 10e-6)
    km = float(ground_error_km(a, b, sub))
    (la, lo), (lb, lob) = earth_point(a, sub), earth_point(b, sub)
    _, _, dist = pyproj.Geod(ellps="WGS84").inv(math.degrees(lo), math.degrees(la),
                                                math.degrees(lob), math.degrees(lb))
    assert km == pytest.approx(dist / 1000.0, rel=5e-3)
    assert 0.5 < km < 3.0


def test_earth_point_matches_pyproj_geos():
    pyproj = pytest.importorskip("pyproj")
    sub = 0.0
    s = los_from_angles(2 * DEG, 4 * DEG)
    lat, lon = earth_point(s, sub)
    # pyproj geos (sweep=x): x = asin(east component), y = atan(north / nadir), radians x h;
    from bench.model.earth import GEO_HEIGHT
    h = GEO_HEIGHT
    geos = pyproj.Proj(proj="geos", h=h, lon_0=0, sweep="x", ellps="WGS84")
    x, y = geos(math.degrees(float(lon)), math.degrees(float(lat)))
    assert x / h == pytest.approx(math.asin(s[0]), abs=1e-9)
    assert y / h == pytest.approx(math.atan(s[2] / -s[1]), abs=1e-9)


def test_earth_point_misses_off_disk():
    lat, lon = earth_point(los_from_angles(0.0, 9.0 * DEG), 0.0)
    assert math.isnan(lat) and math.isnan(lon)
    m = model.Mirror.planar()
    r = _frame(m, 0.0, 9.0 * DEG, truth=(0.0, 9.0 * DEG), sub_lon=0.0)
    assert r["enc_ground_km"] is None and r["truth_ground_km"] is None


def test_haversine_quarter_meridian():
    assert float(haversine_km(0.0, 0.0, math.pi / 2, 0.0)) == pytest.approx(6371.0088 * math.pi / 2, rel=1e-9)


def test_stats_drop_none_and_nan_and_compute_only_what_is_asked():
    vals = [3.0, -4.0, None, float("nan"), 1.0, 2.0]
    s = stats(vals, want=("n", "max", "rms", "mean", "p9973"))
    assert s["n"] == 4 and s["max"] == 4.0
    assert s["rms"] == pytest.approx(math.sqrt((9 + 16 + 1 + 4) / 4))
    assert s["mean"] == pytest.approx(2.5)
    assert s["p9973"] == pytest.approx(np.percentile([3, 4, 1, 2], 99.73))
    assert stats([None], want=("n", "max")) == {"n": 0, "max": None}
    assert "p9973" not in stats([1.0], want=("n", "max"))
    with pytest.raises(ValueError, match="unknown statistic 'median'"):
        stats([1.0], want=("median",))


def _summary(errs, rot=1.0, dt=0.1, truth=True):
    frames = [{"enc_err_urad": e + 1, "truth_err_urad": e if truth else None, "kind": "image",
               "rotation_err_urad": rot, "t_start": i * dt, "t_read": (i + 1) * dt, "settle_ok": 1}
              for i, e in enumerate(errs)]
    return summarize(frames, want=("n", "max", "rms", "p9973"))


def test_frame_time_counts_frame_steps_not_approach_slews():
    kinds = ["space", "image", "image", "image", "space", "image", "image"]
    dts = [2.0, 1.5, 0.2, 0.3, 1.8, 1.1, 0.25]
    t, frames = 0.0, []
    for k, d in zip(kinds, dts):
        frames.append({"kind": k, "t_start": t, "t_read": t + d, "enc_err_urad": 1.0})
        t += d
    s = summarize(frames)
    assert s["frame_time_s"] == {"n": 3, "max": pytest.approx(0.3), "mean": pytest.approx(0.25)}
    assert s["slew_s"]["n"] == 4 and s["slew_s"]["max"] == pytest.approx(2.0)
    assert s["scan_time_s"] == pytest.approx(sum(dts))
    one = summarize(frames[:1])  # a single stare: its one frame is judged
    assert one["frame_time_s"]["max"] == pytest.approx(2.0)


def test_summary_judges_truth_when_present():
    s = _summary([1.0, 2.0, 3.0])
    assert s["source"] == "truth" and s["pointing_urad"]["max"] == 3.0 and s["encoder_urad"]["max"] == 4.0
    assert s["scan_time_s"] == pytest.approx(0.3) and s["frame_time_s"]["max"] == pytest.approx(0.1)
    s = _summary([1.0, 2.0, 3.0], truth=False)
    assert s["source"] == "encoder" and s["pointing_urad"]["max"] == 4.0


def test_verdict_pass_fail_and_reasons():
    crit = Criteria(max_urad=3.5, rms_urad=2.0, p9973_urad=None, max_rotation_urad=0.5,
                    max_frame_time_s=1.0)
    v = judge(_summary([1.0, 2.0, 3.0]), crit)
    assert v.passed is False
    assert [c.name for c in v.checks] == ["max_urad", "rms_urad", "max_rotation_urad", "max_frame_time_s"]
    assert v.reasons == ("RMS pointing error 2.16 µrad > 2 µrad", "max image-rotation error 1 µrad > 0.5 µrad")
    v = judge(_summary([1.0, 2.0, 3.0], rot=0.1), Criteria(max_urad=3.5, max_rotation_urad=0.5))
    assert v.passed and v.line() == "PASS (2 criteria)"
    v = judge(_summary([1.0]), Criteria(max_urad=3.5), status="aborted", reason="stopped by SIGINT")
    assert not v.passed and v.reasons == ("run aborted: stopped by SIGINT",)
    v = judge(summarize([]), Criteria(max_urad=3.5))
    assert v.reasons == ("no frames logged", "max pointing error: no data (limit 3.5 µrad)")
    assert judge(_summary([9.0]), Criteria()).passed  # nothing asked, nothing failed
    assert needed_statistics(Criteria(p9973_urad=5.0)) == {"n", "max", "rms", "p9973"}
    assert needed_statistics(Criteria(max_urad=5.0)) == {"n", "max", "rms"}


def test_encoder_angles_go_through_the_encoder_frame_gimbal():
    # one gimbal, two frames: the encoders read 60 / -25 µrad more than the commanded angles
    # (home switch and encoder zeros), so the encoder-frame index offsets are that much less
    d_b, d_a = 60e-6, -25e-6
    cmd = model.Mirror.planar().perturbed(outer_tilt=(30e-6, -10e-6), beta0=20e-6, alpha0=-40e-6)
    enc = model.Mirror(cmd.outer_axis, cmd.inner_axis, cmd.rest_normal,
                       beta0=cmd.beta0 - d_b, alpha0=cmd.alpha0 - d_a)
    ew, ns = 4 * DEG, -3 * DEG
    beta, alpha = (float(x) for x in cmd.inverse(ew, ns))
    kw = dict(target_ew=ew, target_ns=ns, cmd_beta=beta + 7e-6, cmd_alpha=alpha - 5e-6,
              enc_beta=beta + d_b, enc_alpha=alpha + d_a)
    r = compare_frame(cmd, encoder_minus_commanded=(d_b, d_a), **kw)
    assert r["enc_err_urad"] < 1e-6
    # the encoder line of sight is the encoder angles through the encoder-frame gimbal
    los = np.asarray(enc.forward(beta + d_b, alpha + d_a).los)
    np.testing.assert_allclose([r["enc_los_x"], r["enc_los_y"], r["enc_los_z"]], los, atol=1e-14)
    # the rotation error compares the encoders' pose with the commanded one (7 / -5 µrad off)
    rot = float(enc.forward(beta + d_b, alpha + d_a).rotation) - float(cmd.forward(beta + 7e-6, alpha - 5e-6).rotation)
    assert r["rotation_err_urad"] == pytest.approx(rot * 1e6, abs=1e-6) and abs(rot) > 1e-6
    # the encoder angles through the commanded-frame gimbal count the zeros twice
    wrong = compare_frame(cmd, **kw)
    assert wrong["enc_err_urad"] > 50.0


def test_encoder_curve_note_says_what_the_curve_is_and_why_it_differs():
    from bench.analysis.compare import ENCODER_CURVE_NOTE as note

    assert note.startswith("Encoders vs target: where the encoders say the mirror pointed")
    for why in ("backlash", "mounting", "noise", "truth sensor"):
        assert why in note


def test_the_end_of_run_summary_reads_columns_not_every_frame_row(tmp_path, monkeypatch):
    """The engine's summary reads the columns it needs one at a time (FrameColumns), never
    every logged row at once, and says exactly what the rows would have said."""
    from pathlib import Path

    from bench.store import runlog
    from bench.analysis.compare import SUMMARY_COLUMNS, FrameColumns
    from bench.run.session import run_scene

    calls = []
    real = runlog.RunLog.frames

    def frames(self, run_id, columns=None):
        calls.append(None if columns is None else tuple(columns))
        return real(self, run_id, columns)

    monkeypatch.setattr(runlog.RunLog, "frames", frames)
    scene = Path(__file__).resolve().parents[2] / "scenes" / "sector.toml"
    res = run_scene(scene, out_dir=tmp_path)
    assert calls and all(c is not None and len(c) == 1 for c in calls), calls
    assert {c[0] for c in calls} == set(SUMMARY_COLUMNS)
    with runlog.RunLog(tmp_path / "runlog.sqlite") as log:
        rows = real(log, res.run_id)
        cols = FrameColumns.from_log(log, res.run_id)
    assert len(cols) == len(rows) == res.summary["frames"] > 10
    assert [dict(cols[i]) == {k: r[k] for k in SUMMARY_COLUMNS} for i, r in enumerate(rows)] \
        == [True] * len(rows)
    want = ("n", "max", "rms", "p9973")
    assert summarize(cols, ground=True, want=want) == summarize(rows, ground=True, want=want)
    assert summarize(cols[:1]) == summarize(rows[:1])
