"""Per-frame verdicts (bench.analysis.verdict.judge_frames): one function for the report, frames.csv and
the pytest plugin; judged as the run-level verdict judges (same source, same frame-time rule)."""
from __future__ import annotations

from types import SimpleNamespace

import pytest

from bench.analysis.compare import summarize
from bench.analysis.verdict import FAIL, NA, PASS, judge, judge_frames


def frame(idx, *, kind="image", t0, dt, enc=10.0, truth=None, rot=5.0, repeat=0):
    return {"repeat": repeat, "idx": idx, "kind": kind, "t_start": t0, "t_read": t0 + dt,
            "enc_err_urad": enc, "truth_err_urad": truth, "rotation_err_urad": rot}


def crit(**kw):
    base = dict(max_urad=None, rms_urad=None, p9973_urad=None, max_rotation_urad=None,
                max_frame_time_s=None)
    return SimpleNamespace(**(base | kw))


def scan(truth=True):
    """A space look, 4 image frames, then a resume (clock restarts), 2 more frames."""
    t = lambda i: 30.0 + i if truth else None  # noqa: E731
    return [frame(0, kind="space", t0=0.0, dt=2.0, truth=t(0)),
            frame(1, t0=2.0, dt=1.5, truth=t(1), enc=500.0),   # slew from the space look
            frame(2, t0=3.5, dt=0.2, truth=250.0 if truth else None, rot=-300.0),
            frame(3, t0=3.7, dt=0.7, truth=t(3)),                # slow frame step
            frame(4, t0=4.4, dt=0.2, truth=t(4)),
            frame(5, t0=0.1, dt=3.0, truth=t(5)),                # after a resume: a slew
            frame(6, t0=3.1, dt=0.2, truth=t(6))]


def test_each_frame_on_each_criterion_judged_on_truth_when_present():
    fv = judge_frames(scan(), crit(max_urad=200.0, max_rotation_urad=200.0, max_frame_time_s=0.5))
    assert fv.source == "truth"
    table = {f.id: {c.name: c.result for c in f.checks} for f in fv.frames}
    # frame 1's encoder error (500) is not judged: the truth sensor is
    assert table["0/1"] == {"max_urad": PASS, "max_rotation_urad": PASS, "max_frame_time_s": NA}
    assert table["0/2"] == {"max_urad": FAIL, "max_rotation_urad": FAIL, "max_frame_time_s": PASS}
    assert table["0/3"]["max_frame_time_s"] == FAIL
    assert [f.id for f in fv.frames if f.check("max_frame_time_s").result == NA] == ["0/0", "0/1", "0/5"]
    assert [f.id for f in fv.failing] == ["0/2", "0/3"]
    assert fv.frames[2].failures() == ["pointing error 250 µrad > 200 µrad",
                                       "image-rotation error 300 µrad > 200 µrad"]
    assert fv.counts("max_frame_time_s") == {PASS: 3, FAIL: 1, NA: 3}
    d = fv.to_dict(first=1)
    assert (d["failing"], d["failing_ids"], d["frames"]) == (2, ["0/2"], 7)
    assert "2 of 7 frames fail (repeat/index: 0/2, 0/3)" == fv.line()


def test_encoder_error_judged_without_a_truth_sensor():
    fv = judge_frames(scan(truth=False), crit(max_urad=200.0))
    assert fv.source == "encoder"
    assert [f.id for f in fv.failing] == ["0/1"]
    assert fv.frames[1].error_urad == 500.0


@pytest.mark.parametrize("limits", [dict(max_urad=200.0), dict(max_urad=20.0),
                                    dict(max_rotation_urad=100.0), dict(max_frame_time_s=0.5),
                                    dict(max_frame_time_s=2.5), dict(max_frame_time_s=0.1)])
@pytest.mark.parametrize("truth", [True, False])
def test_run_level_check_fails_exactly_when_a_frame_fails_it(limits, truth):
    frames = scan(truth)
    c = crit(**limits)
    verdict = judge(summarize(frames), c)
    fv = judge_frames(frames, c)
    (name,) = limits
    assert verdict.checks[0].passed == (fv.counts(name)[FAIL] == 0)
    # and the worst judged frame is the run's statistic
    values = {"max_urad": "error_urad", "max_rotation_urad": "rotation_urad",
              "max_frame_time_s": "time_s"}[name]
    judged = [getattr(f, values) for f in fv.frames if f.check(name).result != NA]
    assert max(judged) == pytest.approx(verdict.checks[0].value)


def test_a_stare_with_no_frame_steps_judges_its_frames():
    frames = [frame(0, t0=0.0, dt=0.9)]
    fv = judge_frames(frames, crit(max_frame_time_s=0.5))
    assert fv.frames[0].check("max_frame_time_s").result == FAIL
    assert judge(summarize(frames), crit(max_frame_time_s=0.5)).passed is False


def test_no_per_frame_criteria_and_missing_data():
    fv = judge_frames(scan(), crit(rms_urad=1.0))
    assert fv.limits == {} and all(f.checks == () and f.result == NA for f in fv.frames)
    assert fv.line() == "no per-frame criteria"
    frames = scan(truth=False)
    frames[2]["rotation_err_urad"] = None
    fv = judge_frames(frames, crit(max_rotation_urad=1000.0))
    assert fv.frames[2].check("max_rotation_urad").result == NA
    assert fv.frames[2].check("max_rotation_urad").why == "no data"
    assert fv.frames[3].result == PASS


def test_a_resume_on_a_clock_that_does_not_restart_is_a_slew_too():
    """A real rig's monotonic clock keeps counting across processes: the resumed event (its
    wall time) marks the first frame after it as a slew, in the run verdict and per frame."""
    frames = scan()
    for i, f in enumerate(frames):
        f["wall_time"] = 1000.0 + i
    frames[5].update(t_start=10.0, t_read=13.0)  # no clock restart: 10.0 > frame 4's t_read
    frames[6].update(t_start=13.0, t_read=13.2)
    c = crit(max_frame_time_s=0.5)
    without = judge_frames(frames, c)
    assert without.frames[5].check("max_frame_time_s").result == FAIL  # taken for a step
    fv = judge_frames(frames, c, resumed=[1004.5])
    assert fv.frames[5].check("max_frame_time_s").result == NA
    s = summarize(frames, resumed=[1004.5])
    assert s["frame_time_s"]["max"] == pytest.approx(0.7) and s["slew_s"]["n"] == 3
    assert judge(s, c).passed is False  # frame 3 (0.7 s) still fails; frame 5 is not judged
    assert summarize(frames)["frame_time_s"]["max"] == pytest.approx(3.0)
