"""The engine as a state machine with events and one control door (bench.run.state, events,
control, wait; bench.cli.exits): the transition table, the events a run publishes and their
order, the run-log writer committing frame N before frame N+1 is commanded, displays that fail
or drop without stopping the run, and how the doors combine (the PAUSE file is level-triggered)."""
from __future__ import annotations

import threading

import pytest

from bench.cli.exits import exit_code
from bench.run import events as ev
from bench.run.control import FILE_DOOR, Control
from bench.run.engine import Engine, EngineOptions
from bench.run.result import Cause, RunResult
from bench.run.state import TRANSITIONS, IllegalTransition, RunState, check_transition
from bench.run.wait import Standing, wait_for
from bench.scene.config import load_scene
from bench.scene.planner import make_plan
from bench.store.runlog import RunLog

from tests.bench.test_engine import DRig, scene_file

S = RunState


# -- the transition table ----------------------------------------------------------------------

def test_the_transition_table_is_the_documented_one():
    assert TRANSITIONS[S.PREPARING] == {S.HOMING, S.RUNNING, S.STOPPING, S.FAILED}
    assert TRANSITIONS[S.RUNNING] == {S.PAUSED, S.HOMING, S.STOPPING, S.COMPLETED, S.FAILED}
    assert TRANSITIONS[S.PAUSED] == {S.RUNNING, S.STOPPING, S.FAILED}
    assert TRANSITIONS[S.STOPPING] == {S.ABORTED, S.FAILED}
    assert all(not TRANSITIONS[s] and s.final for s in (S.COMPLETED, S.ABORTED, S.FAILED))
    assert set(TRANSITIONS) == set(RunState)


@pytest.mark.parametrize("old,new", [(S.PREPARING, S.COMPLETED), (S.PAUSED, S.COMPLETED),
                                     (S.COMPLETED, S.RUNNING), (S.ABORTED, S.STOPPING),
                                     (S.STOPPING, S.RUNNING), (S.HOMING, S.PAUSED)])
def test_an_illegal_transition_is_a_bug_that_raises(old, new):
    with pytest.raises(IllegalTransition, match=f"{old.value} -> {new.value}"):
        check_transition(old, new)


def test_every_legal_transition_passes():
    for old, news in TRANSITIONS.items():
        for new in news:
            check_transition(old, new)


# -- a run's events ----------------------------------------------------------------------------

class Recorder(ev.Display):
    def __init__(self):
        super().__init__()
        self.seen: list = []

    def __call__(self, event):
        self.seen.append(event)


def _engine(tmp_path, displays=(), control=None, rig=None, **kw):
    path = scene_file(tmp_path, **kw)
    scene = load_scene(path)
    rig = rig or DRig()
    log = RunLog(tmp_path / "runlog.sqlite")
    eng = Engine(scene, make_plan(scene, rig.config), rig, log, scene_text=path.read_text(),
                 rig_text="double", options=EngineOptions(control_dir=tmp_path),
                 displays=displays, control=control)
    return eng, log, rig


def test_a_run_publishes_its_states_and_each_frame_moved_read_compared_in_order(tmp_path):
    rec = Recorder()
    eng, log, _ = _engine(tmp_path, displays=[rec])
    res = eng.run()
    log.close()
    states = [(e.old, e.new) for e in rec.seen if isinstance(e, ev.StateChanged)]
    assert states == [(S.PREPARING, S.HOMING), (S.HOMING, S.RUNNING), (S.RUNNING, S.COMPLETED)]
    assert isinstance(rec.seen[0], ev.RunStarted) and rec.seen[0].planned == res.frames_planned == 15
    assert isinstance(rec.seen[-1], ev.Finished) and rec.seen[-1].result is res
    per_frame = [type(e).__name__ for e in rec.seen
                 if isinstance(e, (ev.FrameMoved, ev.FrameRead, ev.FrameCompared))]
    assert per_frame == ["FrameMoved", "FrameRead", "FrameCompared"] * 15
    compared = [e for e in rec.seen if isinstance(e, ev.FrameCompared)]
    assert [e.done for e in compared] == list(range(1, 16))
    assert all(e.error_urad == e.record["truth_err_urad"] for e in compared)
    assert res.dropped_updates == 0 and eng.state is S.COMPLETED


def test_the_log_writer_commits_frame_n_before_frame_n_plus_1_is_commanded(tmp_path):
    """Every move command finds all earlier frames already committed in the log file."""
    committed_at_move = []
    eng, log, rig = _engine(tmp_path)

    def move_hook(axis, n):
        if axis.name == "axis_ew":
            with RunLog(tmp_path / "runlog.sqlite", readonly=True) as other:
                committed_at_move.append(len(other.frames(eng.run_id)) if eng.run_id else 0)

    for ax in rig.axes.values():
        ax.hooks["move"] = move_hook
    eng.run()
    log.close()
    assert committed_at_move == list(range(15))  # frame k is commanded with k frames committed


def test_a_display_that_raises_is_detached_counted_and_logged_and_the_run_goes_on(tmp_path):
    class Broken(ev.Display):
        name = "broken view"

        def __call__(self, event):
            if isinstance(event, ev.FrameCompared) and event.done == 3:
                raise RuntimeError("view crashed")

    broken, rec = Broken(), Recorder()
    eng, log, _ = _engine(tmp_path, displays=[broken, rec])
    res = eng.run()
    warnings = [e["message"] for e in log.events(res.run_id, "warning")]
    log.close()
    assert res.status == "completed" and res.frames_logged == 15
    assert broken.lost == "RuntimeError: view crashed" and broken.dropped == 1
    assert warnings == ["broken view lost (RuntimeError: view crashed); the run went on"]
    assert sum(isinstance(e, ev.FrameCompared) for e in rec.seen) == 15  # the others still see all
    assert res.dropped_updates == 1


def test_a_writer_that_raises_stops_the_run(tmp_path):
    """Writers never drop: a log that cannot take a frame ends the run (here a bug: failed)."""
    eng, log, _ = _engine(tmp_path)

    def bad_writer(event):
        if isinstance(event, ev.FrameCompared) and event.done == 2:
            raise KeyError("writer bug")

    eng.bus.writers.append(bad_writer)
    with pytest.raises(KeyError):
        eng.run()
    row = log.run(eng.run_id)
    log.close()
    assert (row["status"], eng.state) == ("failed", S.FAILED)


def test_warnings_are_events_logged_without_a_progress_stream(tmp_path):
    rec = Recorder()
    path = scene_file(tmp_path)
    scene = load_scene(path)
    rig = DRig()
    log = RunLog(tmp_path / "runlog.sqlite")
    eng = Engine(scene, make_plan(scene, rig.config), rig, log, scene_text=path.read_text(),
                 rig_text="double", options=EngineOptions(control_dir=tmp_path, progress=None),
                 displays=[rec], start_events=[("warning", "approach differs from the fit")])
    res = eng.run()
    logged = [e["message"] for e in log.events(res.run_id, "warning")]
    log.close()
    assert logged == ["approach differs from the fit"]
    assert [e.text for e in rec.seen if isinstance(e, ev.Warning)] == logged


# -- the control door --------------------------------------------------------------------------

def test_the_pause_file_is_level_triggered_and_a_resume_from_another_door_is_refused(tmp_path):
    c = Control(tmp_path)
    assert c.paused_by() is None and c.stop_requested() is None
    (tmp_path / "PAUSE").touch()
    assert c.paused_by() == FILE_DOOR
    why = c.resume("http")
    assert why is not None and "PAUSE" in why and "until it is removed" in why
    assert c.paused_by() == FILE_DOOR  # still held
    (tmp_path / "PAUSE").unlink()
    assert c.paused_by() is None


def test_a_pause_from_another_door_holds_until_a_resume_and_both_must_release(tmp_path):
    c = Control(tmp_path)
    c.pause("plugin")
    c.pause("http")  # idempotent: the first door is kept
    assert c.paused_by() == "plugin"
    (tmp_path / "PAUSE").touch()
    assert c.resume("plugin") is not None  # the file still holds
    (tmp_path / "PAUSE").unlink()
    assert c.paused_by() is None
    c.pause("plugin")
    (tmp_path / "PAUSE").touch()
    (tmp_path / "PAUSE").unlink()  # removing a file that did not pause it releases nothing
    assert c.paused_by() == "plugin"
    assert c.resume("plugin") is None and c.paused_by() is None


def test_stop_wins_and_the_first_reason_is_kept(tmp_path):
    c = Control(tmp_path)
    c.pause("plugin")
    c.stop("stopped by plugin")
    c.stop("stopped by SIGTERM")
    (tmp_path / "STOP").touch()
    assert c.stop_requested() == "stopped by plugin"


def test_the_stop_file_is_a_door_and_names_itself(tmp_path):
    c = Control(tmp_path)
    (tmp_path / "STOP").touch()
    assert c.stop_requested() == f"stopped by STOP file {tmp_path / 'STOP'}"


def test_a_run_paused_and_stopped_through_another_door_from_another_thread(tmp_path):
    """The plugin's door: pause after frame 3, resume, pause again, then stop (no files)."""
    control = Control(tmp_path)
    rec = Recorder()

    class Operator(ev.Display):
        def __call__(self, event):
            if isinstance(event, ev.FrameCompared) and event.done in (3, 6):
                control.pause("plugin")
            if isinstance(event, ev.Paused):
                # another thread answers, as an operator at a live view would
                action = (lambda: control.resume("plugin")) if event.t is not None and len(
                    [e for e in rec.seen if isinstance(e, ev.Paused)]) == 1 else (
                    lambda: control.stop("stopped by plugin"))
                threading.Timer(0.05, action).start()

    eng, log, _ = _engine(tmp_path, displays=[rec, Operator()], control=control)
    eng.opt.pause_poll_s = 0.01
    res = eng.run()
    pauses = [e["message"] for e in log.events(res.run_id, "pause")]
    resumes = [e["message"] for e in log.events(res.run_id, "resume")]
    log.close()
    assert (res.status, res.reason, res.cause, exit_code(res)) == (
        "aborted", "stopped by plugin", Cause.STOPPED, 130)
    assert res.frames_logged == 6
    assert pauses == ["paused by plugin; axes standing"] * 2 and resumes == ["resumed from plugin"]
    states = [e.new for e in rec.seen if isinstance(e, ev.StateChanged)]
    assert states == [S.HOMING, S.RUNNING, S.PAUSED, S.RUNNING, S.PAUSED, S.STOPPING, S.ABORTED]


# -- the one wait ------------------------------------------------------------------------------

def test_wait_for_returns_the_probe_answer_or_the_timeout_and_checks_between_polls():
    t = [0.0]
    calls = []

    def sleep(dt):
        t[0] += dt

    answers = iter([None, None, "there"])
    assert wait_for(lambda: next(answers), now=lambda: t[0], sleep=sleep, poll_s=0.5, start=0.0,
                    timeout_s=10, on_timeout=lambda: "late", between=lambda: calls.append(t[0])) == "there"
    assert calls == [0.0, 0.5] and t[0] == 1.0
    t[0] = 0.0
    assert wait_for(lambda: None, now=lambda: t[0], sleep=sleep, poll_s=0.5, start=0.0,
                    timeout_s=2, on_timeout=lambda: "late") == "late"
    assert t[0] == 2.0

    def stop():
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        wait_for(lambda: None, now=lambda: 0.0, sleep=sleep, poll_s=1, start=0.0, timeout_s=5,
                 on_timeout=lambda: None, between=stop)


def test_standing_counts_only_while_nothing_moves():
    st = Standing()
    assert st.for_s(True, 1.0) == 0.0
    assert st.for_s(False, 2.0) == 0.0
    assert st.for_s(False, 2.75) == 0.75
    assert st.for_s(True, 3.0) == 0.0 and st.for_s(False, 4.0) == 0.0


# -- exit codes: mapped by the front ends from the result --------------------------------------

def _result(status="completed", cause=None, passed=True, after=()):
    from bench.analysis.verdict import Verdict

    return RunResult(1, status, None, {}, Verdict(passed, (), ()), cause, "log", 1, 1,
                     after=list(after))


@pytest.mark.parametrize("kw,code", [
    ({}, 0), ({"passed": False}, 1), ({"cause": Cause.STOPPED, "status": "aborted"}, 130),
    ({"cause": Cause.DEVICE, "status": "aborted"}, 3), ({"cause": Cause.LOST_STEPS}, 3),
    ({"cause": Cause.STORAGE}, 4), ({"after": [Cause.STORAGE]}, 4),
    ({"after": [Cause.STORAGE], "passed": False}, 4),
    ({"cause": Cause.STOPPED, "after": [Cause.STORAGE]}, 130),
    ({"cause": Cause.STOPPED, "after": [Cause.CLOSE_FAILED]}, 3),
])
def test_exit_codes_come_from_the_cause(kw, code):
    assert exit_code(_result(**kw)) == code


# -- the per-frame conversions on floats are the configuration's, bit for bit -----------------

def test_scales_are_bit_identical_to_the_configuration_and_the_planner():
    import numpy as np

    from bench.run.motion import ROLES, Scales
    from bench.scene.config import load_rig
    from bench.scene.motion import move_time

    from pathlib import Path

    rigs = Path(__file__).resolve().parents[2] / "rigs"
    rng = np.random.default_rng(7)
    for rig in (None, rigs / "sim-serial.toml", rigs / "sim-can.toml"):
        cfg = load_rig(rig)
        sc = Scales(cfg)
        for i, r in enumerate(ROLES):
            a, e = cfg.axes[r], cfg.encoders[r]
            for v in [0, 1, -1, 2 ** 31 - 1, -(2 ** 31)] + [int(x) for x in rng.integers(-2 ** 40, 2 ** 40, 200)]:
                assert sc.step_angle(i, v) == float(a.to_angle(v))
                assert sc.count_angle(i, v) == float(e.to_angle(v))
                assert sc.move_s(i, v) == float(move_time(v, a.max_speed, a.accel))
