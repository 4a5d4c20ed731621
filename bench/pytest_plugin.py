"""pytest plugin for acceptance scripts: a ``rig`` fixture, simulated unless ``--rig FILE``.

Acceptance scripts are ordinary pytest tests::

    def test_full_disk(run_scene):
        result = run_scene("scenes/full_disk.toml")
        assert result.passed, result.describe()
        assert result.failing_frames == (), result.describe()

Fixtures:
  ``rig``        (session) a :class:`BenchRig`: the rig configuration (``--rig FILE``, or the
                 built-in simulated rig), where runs are logged, ``run_scene(path)`` and
                 ``open()`` (the open devices, for scripts that drive them directly).
  ``run_scene``  ``run_scene(path, **kw) -> SceneResult`` on that rig, recording the run id,
                 exit code, verdict, failing frames and error statistics as JUnit properties
                 (``--junitxml``).
A :class:`SceneResult` is the engine's ``RunResult`` (``passed``, ``verdict``, ``summary``,
``exit_code``, ``status``, ...) plus the events it published (``events``: warnings, faults,
pauses as ``(kind, text)``; also JUnit properties ``event_<kind>``) and the per-frame verdicts the report gives
(:func:`bench.analysis.verdict.judge_frames`): ``frame_verdicts``, ``failing_frames`` (ids
``repeat/index``) and ``failing_count``; ``describe()`` is a one-line assertion message.
A run whose log failed (disk full, I/O error, read-only: a storage fault) has ``exit_code`` 4,
its ``reason`` names the log file and SQLite's reason, and the JUnit properties say so
(``exit_code``, ``run_status``, ``run_reason``); when the log cannot even be read back, the
frame verdicts are empty and ``log_error`` (also a property) says why.
A continuous sweep's result also has ``sweep`` (``{"rate_deg_s", "rows"}`` from its log, None
for a run that swept nothing) and its statistics (``summary["cross_scan_urad"]``,
``["along_scan_urad"]``, ``["smear_urad"]``); the JUnit properties carry them as
``cross_scan_max_urad``, ``cross_scan_rms_urad``, ``along_scan_max_urad``, ...,
``smear_max_urad``, ``smear_rms_urad``, ``sweep_rate_deg_s`` and ``sweep_rows``.
Runs are logged in ``--bench-out DIR`` (default: a session temporary folder).
"""
from __future__ import annotations

import math
from pathlib import Path

import pytest


def pytest_addoption(parser):
    group = parser.getgroup("scanbench")
    group.addoption("--rig", action="store", default=None, metavar="FILE",
                    help="rig TOML file for acceptance tests (default: the simulated rig)")
    group.addoption("--bench-out", action="store", default=None, metavar="DIR",
                    help="folder for acceptance runs' log (default: a temporary folder)")


class SceneResult:
    """A run of a scene: the engine's ``RunResult`` (its attributes are this object's) and
    every frame's verdict against the scene's per-frame criteria."""

    def __init__(self, result, frame_verdicts, log_error: str | None = None, events=(),
                 retries: int = 0, bus: dict | None = None, traces=(), sweep: dict | None = None):
        self.result = result
        self.frame_verdicts = frame_verdicts
        self.log_error = log_error  # why the frames could not be read back (storage fault)
        # the run's notable events (warnings, retries, faults, pauses), as the recorder saw them
        self.events = list(events)
        self.retries = retries  # requests the drivers re-sent (faults they absorbed)
        # the run's bus counts from its log (bench.store.bus: every part of a resumed run)
        # and the bus trace files its links wrote
        self.bus = bus
        self.traces = list(traces)
        # a continuous sweep's rate and rows from its log (None: the run swept nothing)
        self.sweep = sweep

    def __getattr__(self, name):  # only for names this class does not have
        if name in ("result", "frame_verdicts", "log_error", "events", "retries", "bus", "traces",
                    "sweep"):
            raise AttributeError(name)
        return getattr(self.result, name)

    @property
    def exit_code(self) -> int:
        """The exit code `bench scan` gives this run (:func:`bench.cli.exits.exit_code`)."""
        from bench.cli.exits import exit_code

        return exit_code(self.result)

    @property
    def failing_frames(self) -> tuple[str, ...]:
        """Ids (``repeat/index``) of the frames that fail a per-frame criterion, in scan order."""
        return tuple(f.id for f in self.frame_verdicts.failing)

    @property
    def failing_count(self) -> int:
        return len(self.frame_verdicts.failing)

    @property
    def statistics(self) -> dict:
        """The run's statistics (:func:`bench.analysis.compare.summarize`)."""
        return self.result.summary

    def describe(self) -> str:
        """One line for an assertion: exit code, verdict and the failing frames."""
        frames = (self.frame_verdicts.line() if self.log_error is None
                  else f"no frame verdicts: {self.log_error}")
        return (f"run {self.result.run_id} exit {self.exit_code}: {self.result.verdict.line()}; "
                f"{frames}")

    def __repr__(self) -> str:
        return (f"SceneResult(run_id={self.result.run_id}, status={self.result.status!r}, "
                f"passed={self.passed}, exit_code={self.exit_code}, "
                f"failing_frames={self.failing_count})")


def _frame_verdicts(result, scene_path, scene=None):
    """The per-frame verdicts of a finished run, from its log (judged as the report judges),
    and None; or, when the log cannot be read back (a storage fault), no verdicts and why. The
    log is opened read-only: reading it back never writes (a full or read-only disk)."""
    from bench.scene.config import load_scene
    from bench.errors import StorageFault
    import sqlite3

    from bench.store.runlog import RunLog, RunLogError, storage_fault
    from bench.analysis.verdict import judge_frames

    criteria = (scene if scene is not None else load_scene(scene_path)).criteria
    try:
        with RunLog(result.log_path, readonly=True) as log:
            frames = log.frames(result.run_id)
            resumed = [e["wall_time"] for e in log.events(result.run_id, "resumed")]
            bus, traces = log.bus(result.run_id), log.traces(result.run_id)
            swept = log.sweep_rows(result.run_id)
    except (StorageFault, RunLogError, sqlite3.OperationalError) as exc:
        # the log's storage failed, or the log is damaged, after the run
        fault = exc if isinstance(exc, RunLogError) else storage_fault(result.log_path, exc)
        if fault is None:
            raise
        return judge_frames([], criteria), str(fault), None, [], None
    sweep = None
    if swept:  # a continuous sweep: its optical rate (every row's) and how many rows
        sweep = {"rate_deg_s": math.degrees(float(swept[0]["rate"])), "rows": len(swept)}
    return judge_frames(frames, criteria, resumed), None, bus, traces, sweep


class EventRecorder:
    """A display of the run's events (:mod:`bench.run.events`) for the JUnit properties: the
    warnings, faults, pauses and resumes as ``(kind, text)``, and the retries counted."""

    name = "JUnit recorder"

    def __init__(self):
        self.seen: list[tuple[str, str]] = []
        self.retries = 0

    def __call__(self, event) -> None:
        from bench.run import events as ev

        if isinstance(event, ev.Retry):
            self.retries += 1
        elif isinstance(event, (ev.Warning, ev.Fault, ev.Paused, ev.Resumed)):
            self.seen.append((ev.log_kind(event) or type(event).__name__, event.message or ""))


class BenchRig:
    """The rig acceptance scripts run on: its configuration and where its runs are logged."""

    def __init__(self, rig_path: str | None, out_dir):
        from bench.scene.config import load_rig

        self.path = rig_path
        self.config = load_rig(rig_path)   # InputError (file:key) on a bad rig file
        self.out_dir = Path(out_dir)

    @property
    def simulated(self) -> bool:
        return bool(self.config.simulated)

    @property
    def log_path(self) -> Path:
        return self.out_dir / "runlog.sqlite"

    def run_scene(self, scene_path, *, resume: int | None = None, **kw) -> SceneResult:
        """Run a scene on this rig; returns a :class:`SceneResult` (the engine's
        ``RunResult``: verdict, statistics, exit code; and the per-frame verdicts)."""
        from bench.run.session import run_scene as _run

        recorder = EventRecorder()
        displays = [recorder, *kw.pop("displays", ())]
        result = _run(scene_path, rig_cfg=self.config, out_dir=self.out_dir, resume=resume,
                      displays=displays, **kw)
        verdicts, log_error, bus, traces, sweep = _frame_verdicts(result, scene_path, kw.get("scene"))
        return SceneResult(result, verdicts, log_error, events=recorder.seen,
                           retries=recorder.retries, bus=bus, traces=traces, sweep=sweep)

    def open(self):
        """The open rig (context manager): devices for scripts that drive them directly."""
        from bench.run.rig import open_rig

        return open_rig(self.config)

    def __repr__(self) -> str:
        return f"BenchRig({self.config.name!r}, simulated={self.simulated}, out={str(self.out_dir)!r})"


@pytest.fixture(scope="session")
def rig(request, tmp_path_factory) -> BenchRig:
    """The acceptance rig: ``--rig FILE``, or the built-in simulated rig."""
    out = request.config.getoption("--bench-out")
    return BenchRig(request.config.getoption("--rig"),
                    Path(out) if out else tmp_path_factory.mktemp("bench-runs"))


@pytest.fixture(name="run_scene")
def run_scene_fixture(rig, request):
    """``run_scene(path, **kw) -> RunResult`` on the session's rig; results go to JUnit XML."""

    def record_property(name, value):
        # the test's user properties: written to each <testcase> by --junitxml (without the
        # record_property fixture's warning under the default xunit2 family)
        request.node.user_properties.append((name, value))

    def _run(scene_path, **kw):
        result = rig.run_scene(scene_path, **kw)
        s = result.summary
        record_property("scene", str(scene_path))
        record_property("run_id", result.run_id)
        record_property("run_status", result.status)
        record_property("exit_code", result.exit_code)
        if result.reason:  # why the run did not complete (device or storage fault, stop)
            record_property("run_reason", result.reason)
        if result.log_error is not None:
            record_property("log_error", result.log_error)
        record_property("verdict", "PASS" if result.passed else "FAIL")
        record_property("frames", f"{result.frames_logged}/{result.frames_planned}")
        record_property("judged_on", s.get("source"))
        for name, value in _statistics(s):
            record_property(name, value)
        if result.sweep is not None:
            record_property("sweep_rate_deg_s", f"{result.sweep['rate_deg_s']:.6g}")
            record_property("sweep_rows", result.sweep["rows"])
        fv = result.frame_verdicts
        record_property("retries", result.retries)
        record_property("failing_frames", result.failing_count)
        if result.failing_count:
            record_property("failing_frame_ids", " ".join(result.failing_frames[:FIRST_FAILING])
                            + (" ..." if result.failing_count > FIRST_FAILING else ""))
        for name in fv.limits:
            record_property(f"failing_{name}", fv.counts(name)["fail"])
        if result.verdict.reasons:
            record_property("reasons", "; ".join(result.verdict.reasons))
        for kind, text in result.events:  # warnings, faults, pauses: as the run published them
            record_property(f"event_{kind}", text)
        for name, value in _bus_properties(result.bus):
            record_property(name, value)
        for t in result.traces:
            record_property("bus_trace", f"{t['link']}: {t['path']}")
        record_property("log", result.log_path)
        return result

    return _run


FIRST_FAILING = 10  # failing frame ids in the JUnit properties



def _bus_properties(bus: dict | None):
    """(property, value) of the run's bus counts: all links, then each link by name."""
    if bus is None:
        return
    yield "bus_transactions", bus["transactions"]
    yield "bus_wire_s", f"{bus['wire_s']:.6f}"
    for link, c in bus["links"].items():
        for k in ("transactions", "bytes_sent", "bytes_received"):
            yield f"bus[{link}]_{k}", c[k]
        yield f"bus[{link}]_wire_s", f"{c['wire_s']:.6f}"


def _statistics(s: dict):
    """(property name with its unit, value) for the run's statistics (3 decimals)."""
    for section, prefix, unit in (("pointing_urad", "pointing", "urad"),
                                  ("encoder_urad", "encoder", "urad"),
                                  ("rotation_urad", "rotation", "urad"),
                                  ("ground_km", "ground", "km"),
                                  # continuous sweeps: the frame windows' figures
                                  ("cross_scan_urad", "cross_scan", "urad"),
                                  ("along_scan_urad", "along_scan", "urad"),
                                  ("smear_urad", "smear", "urad"),
                                  ("frame_time_s", "frame_time", "s"),
                                  ("slew_s", "slew", "s")):
        st = s.get(section) or {}
        for k in ("max", "rms", "p9973", "mean"):
            if st.get(k) is not None:
                yield f"{prefix}_{k}_{unit}", f"{st[k]:.3f}"
    if s.get("scan_time_s") is not None:
        yield "scan_time_s", f"{s['scan_time_s']:.3f}"
