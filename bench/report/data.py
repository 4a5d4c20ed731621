"""What a report is drawn from: the logged run read back from the run log (its scene and rig
rebuilt from the texts the log keeps, the calibration it scanned with) and the statistics and
verdicts computed from its frames (:func:`collect`)."""
from __future__ import annotations

import datetime as _dt
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from bench.analysis.compare import summarize
from bench.analysis.verdict import FrameVerdicts, Verdict, judge, judge_frames, needed_statistics
from bench.errors import InputError
from bench.store.runlog import RunLog, RunLogError

if TYPE_CHECKING:  # at run time scene_of_run and rig_of_run import bench.scene.config when called
    from bench.scene.config import RigConfig, Scene

DEG = 180.0 / math.pi


def scene_of_run(run: dict) -> tuple[Scene, None] | tuple[None, str]:
    """The run's scene rebuilt from the text stored in the log, read as if it were still at
    its path (so a relative ``[mirror] calibration`` is found): (scene, None), or (None, why
    it no longer loads)."""
    from bench.scene.config import scene_from_text

    try:
        return scene_from_text(run["scene_text"], run["scene_path"]), None
    except InputError as exc:
        return None, str(exc)


def rig_of_run(run: dict) -> RigConfig | None:
    """The run's rig configuration rebuilt from the rig text in the log, or None (a text
    that is neither the rig's TOML nor its JSON, e.g. a test double's)."""
    from bench.scene.config import logged_rig

    try:
        rig = logged_rig(run.get("rig_text") or "", str(run.get("rig_path") or "rig"))
    except (InputError, OSError, ValueError, TypeError):  # the report is drawn without it
        return None
    return None if isinstance(rig, dict) else rig


_CAL_LINE = re.compile(r"^# mirror: calibration (.+) \(sha256 ([0-9a-f]+)\)$", re.M)


def calibration_of_run(run: dict, scene=None) -> dict | None:
    """The calibration file the run scanned with, or None: ``bench scan`` notes it in the
    logged scene text (``[mirror] calibration`` and ``--calibration`` alike); else the
    rebuilt scene's ``[mirror] calibration``."""
    found = _CAL_LINE.findall(run.get("scene_text") or "")
    if found:
        path, sha = found[-1]
        return {"path": path, "sha256": sha}
    cal = getattr(scene, "calibration", None)
    return None if cal is None else {"path": str(cal.path), "sha256": cal.sha256}


def utc(t: float | None) -> str | None:
    """Unix seconds -> ``YYYY-MM-DD HH:MM:SS UTC`` (None stays None)."""
    if t is None:
        return None
    return _dt.datetime.fromtimestamp(float(t), _dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


@dataclass
class ReportData:
    """Everything a report is drawn from: the logged run and what is computed from it."""

    run: dict
    frames: list
    events: list
    scene: Scene | None
    scene_error: str | None
    rig: RigConfig | None
    summary: dict
    verdict: Verdict
    frame_verdicts: FrameVerdicts
    resumes: list = field(default_factory=list)  # frame index of the first frame after each resume
    bus: dict | None = None       # the run's bus counts (bench.store.bus), None if not logged
    traces: list = field(default_factory=list)   # the bus trace files its links wrote
    sweep: list = field(default_factory=list)    # its swept rows' streams (RunLog.sweep_rows)

    @property
    def criteria(self):
        return self.scene.criteria if self.scene is not None else None

    @property
    def source(self) -> str:
        return self.summary["source"]

    @property
    def mounting(self):
        return getattr(self.rig, "mounting", None)

    def rig_name(self) -> str:
        if self.rig is not None:
            return self.rig.name
        path = self.run.get("rig_path")
        return Path(path).stem if path else "unknown"

    def mirror_text(self) -> str:
        cal = calibration_of_run(self.run, self.scene)
        if cal is not None:
            return f"calibration {cal['path']} (sha256 {cal['sha256'][:12]}\u2026), general gimbal"
        if self.scene is not None:
            return f"{self.scene.mirror_mode} mirror (nominal model)"
        return "unknown (the logged scene no longer loads)"


def collect(log: RunLog, run_id: int) -> ReportData:
    """Read run ``run_id`` from the log and compute its statistics and verdicts."""
    try:
        run = log.run(run_id)
    except RunLogError:
        raise InputError(f"no run {run_id} in {log.path}", "RUN") from None
    frames = log.frames(run_id)
    events = log.events(run_id)
    scene, scene_error = scene_of_run(run)
    criteria = scene.criteria if scene is not None else None
    geo = scene is not None and scene.sub_lon is not None
    resumed = [e["wall_time"] for e in events if e["kind"] == "resumed"]
    summary = summarize(frames, ground=geo, want=sorted(needed_statistics(criteria)),
                        resumed=resumed)
    verdict = judge(summary, criteria, status=run["status"], reason=run["reason"])
    if scene_error is not None:  # its criteria are unknown: the run cannot be said to pass
        verdict = Verdict(False, verdict.checks, verdict.reasons + (
            f"criteria not judged: the logged scene no longer loads ({scene_error})",))
    return ReportData(run, frames, events, scene, scene_error, rig_of_run(run), summary, verdict,
                      judge_frames(frames, criteria, resumed), _resumes(frames, events),
                      log.bus(run_id), log.traces(run_id), log.sweep_rows(run_id))


def _resumes(frames, events) -> list[int]:
    """For each ``resumed`` event, the index of the first frame logged after it (by wall
    time; len(frames) when none was)."""
    walls = [f.get("wall_time") for f in frames]
    out = []
    for e in events:
        if e["kind"] != "resumed":
            continue
        i = next((k for k, w in enumerate(walls) if w is not None and w > e["wall_time"]), len(frames))
        out.append(i)
    return out


