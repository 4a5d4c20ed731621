"""Shared by the fault-matrix, lost-step and soak tests: scenes and rigs as text, and one
``bench scan`` run in-process with hooks that arm a fault after k logged frames, record the
typed error the engine caught, and look at the plant when the run is finished."""
from __future__ import annotations

import contextlib
import io
import sys
from dataclasses import dataclass, field
from pathlib import Path

import bench.run.rig as bench_rig
from bench.cli import main
from bench.run.engine import Engine
from bench.store.runlog import RunLog

ROOT = Path(__file__).resolve().parents[2]

SCENE = """
name = "{name}"
[mirror]
mode = "planar"
[region]
kind = "box"
ew_min_deg = -2.0
ew_max_deg = 2.0
ns_min_deg = -1.0
ns_max_deg = 1.0
[frame]
ew_deg = 1.0
ns_deg = 1.0
[settle]
kind = "dwell"
dwell_s = 0.0
[lost_steps]
threshold_counts = {threshold}
action = "{action}"
[criteria]
max_urad = 100000.0
"""
BOX_FRAMES = 15  # 5 x 3 frames of 1 deg over the 4 x 2 deg box


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """``bench ARGV`` in-process: (exit code, stdout, stderr); argparse's exits included."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse errors
            code = exc.code
    return code, out.getvalue(), err.getvalue()


def scene_text(name: str = "matrix", threshold: int = 400, action: str = "abort") -> str:
    """The 15-frame box scene (dwell 0, lenient criteria) with a lost-step rule."""
    return SCENE.format(name=name, threshold=threshold, action=action)


def rig_text(name: str, **replace) -> str:
    """A shipped simulated rig's text; ``sim-rtu`` is ``sim`` with its Modbus on RTU.
    ``replace`` maps an exact text of the file to its replacement."""
    if name == "sim-rtu":
        text = (ROOT / "rigs" / "sim.toml").read_text()
        text = text.replace('bus = "tcp"', 'bus = "rtu"').replace('name = "sim"', 'name = "sim-rtu"')
    else:
        text = (ROOT / "rigs" / f"{name}.toml").read_text()
    for old, new in replace.items():
        assert old in text, f"{name}: {old!r} not in the rig"
        text = text.replace(old, new)
    return text


@dataclass
class Arm:
    """Arm ``kind`` for ``count`` transactions on ``role``'s injector after ``after`` frames."""

    role: str
    kind: str
    after: int = 3
    count: int = 1
    latency_s: float | None = None   # the injector's latency for this fault (None: its default)


@dataclass
class ScanOutcome:
    code: int
    status: str
    reason: str | None
    planned: int
    frames: list[dict]
    events: list[dict]
    error_type: type | None          # the exception the engine caught when it stopped the axes
    moving_after_stop: dict          # plant axis -> moving, 0.5 s (rig clock) after the run ended
    injected: list                   # FaultRecord of every injector, all roles
    stdout: str
    stderr: str
    extra: dict = field(default_factory=dict)

    def kinds(self, kind: str) -> list[dict]:
        return [e for e in self.events if e["kind"] == kind]


def run_scan(tmp_path: Path, monkeypatch, scene: str, rig: str, arm: Arm | None = None,
             on_open=None) -> ScanOutcome:
    """``bench scan SCENE --rig RIG --out DIR`` in-process; returns what the run left behind.

    ``on_open(rig)`` is called with the open rig before the run (to change the plant)."""
    (tmp_path / "scene.toml").write_text(scene)
    (tmp_path / "rig.toml").write_text(rig)
    cap: dict = {"frames": 0}
    open_rig = bench_rig.open_rig
    log_frame = RunLog.log_frame
    finish = RunLog.finish
    stop_all = Engine._stop_all

    def open_hook(cfg, **kw):
        r = open_rig(cfg, **kw)
        cap["rig"] = r
        if on_open is not None:
            on_open(r)
        return r

    def log_hook(self, run_id, rec, samples=()):
        out = log_frame(self, run_id, rec, samples)
        cap["frames"] += 1
        if arm is not None and cap["frames"] == arm.after:
            inj = cap["rig"].sim.faults[arm.role]
            if arm.latency_s is not None:
                inj.latency_s = arm.latency_s
            inj.arm(arm.kind, arm.count)
        return out

    def stop_hook(self):
        cap["error_type"] = sys.exc_info()[0]
        return stop_all(self)

    def finish_hook(self, run_id, status, reason=None):
        rig = cap["rig"]
        cap["at_finish"] = {r: (a.moving, a.position, a.target) for r, a in rig.sim.plant.axes.items()}
        rig.clock.sleep(0.5)   # simulated time: whatever was still moving has had time to stop
        cap["moving"] = {r: a.moving for r, a in rig.sim.plant.axes.items()}
        return finish(self, run_id, status, reason)

    out, err = io.StringIO(), io.StringIO()
    out_dir = tmp_path / "out"
    with monkeypatch.context() as m:
        m.setattr(bench_rig, "open_rig", open_hook)
        m.setattr(RunLog, "log_frame", log_hook)
        m.setattr(RunLog, "finish", finish_hook)
        m.setattr(Engine, "_stop_all", stop_hook)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(["scan", str(tmp_path / "scene.toml"), "--rig", str(tmp_path / "rig.toml"),
                         "--out", str(out_dir)])
    injected = []
    sim = cap["rig"].sim
    for inj in {id(i): i for i in sim.faults.values()}.values():
        injected += inj.log
    with RunLog(out_dir / "runlog.sqlite") as log:
        row = log.run(1)
        frames = log.frames(1)
        events = log.events(1)
    return ScanOutcome(code, row["status"], row["reason"], row["planned_frames"], frames, events,
                       cap.get("error_type"), cap.get("moving", {}), injected, out.getvalue(),
                       err.getvalue(), {"rig": cap["rig"], "at_finish": cap.get("at_finish")})
