"""What the live page shows, as JSON-ready dicts (no web library here).

A :class:`LiveState` is one run's view: its header (scene, rig, planned frames, criteria), the
plan on the map (every planned target, the Earth disk or region outline), the frames done (each
with its judged pointing error), the latest readings, the events, the engine's state and, at
the end, the verdict. It changes only through :meth:`LiveState.apply` of *updates* (dicts with
a ``type``), the same updates that are pushed to the viewers: a page that applies the snapshot
and then the updates after it shows what a fresh snapshot shows.

Updates come from the engine's events (:func:`updates_of_event`, in-process, off the engine
thread) or from the run log's rows (:mod:`bench.live.follow`, another process).
"""
from __future__ import annotations

import math
import time
from typing import Any, Iterable, Mapping

_DEG = 180.0 / math.pi
MAX_EVENTS = 500  # events kept for the page (the run log keeps them all)
FINAL_STATES = ("completed", "aborted", "failed")


def _num(v: Any) -> float | None:
    """A finite float, or None (JSON has no NaN)."""
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def _deg(v: Any) -> float | None:
    f = _num(v)
    return None if f is None else f * _DEG


def frame_view(rec: Mapping) -> dict:
    """One logged frame (a run-log frames row, or the record the engine commits) for the page:
    targets and encoder angles in degrees, errors in µrad, the judged error ``e`` (the truth
    sensor's when the frame has one, else the encoders', as the verdict judges)."""
    truth_err = _num(rec.get("truth_err_urad"))
    enc_err = _num(rec.get("enc_err_urad"))
    return {
        "r": int(rec.get("repeat") or 0), "i": int(rec.get("idx") or 0),
        "k": str(rec.get("kind") or "image"),
        "ew": _deg(rec.get("target_ew")), "ns": _deg(rec.get("target_ns")),
        "e": truth_err if truth_err is not None else enc_err,
        "ee": enc_err, "te": truth_err,
        "t": _num(rec.get("t_read")), "w": _num(rec.get("wall_time")),
        "cn": rec.get("enc_counts_ns"), "ce": rec.get("enc_counts_ew"),
        "eb": _deg(rec.get("enc_beta")), "ea": _deg(rec.get("enc_alpha")),
        "tx": _deg(rec.get("truth_ew")), "ty": _deg(rec.get("truth_ns")),
        "so": None if rec.get("settle_ok") is None else bool(rec.get("settle_ok")),
    }


def _rings(geom) -> list[list[list[float]]]:
    """Outer rings of a shapely (multi)polygon, in degrees."""
    if geom is None:
        return []
    parts = getattr(geom, "geoms", None)
    polys = list(parts) if parts is not None else [geom]
    out = []
    for p in polys:
        ext = getattr(p, "exterior", None)
        if ext is None:
            continue
        out.append([[round(x * _DEG, 5), round(y * _DEG, 5)] for x, y in ext.coords])
    return out


def plan_view(run: Mapping) -> dict:
    """The run's plan for the map, rebuilt from the scene and rig texts the log keeps (the same
    way in-process and from another process): every planned target (degrees), the Earth disk
    (a full-disk scene) and the region outline, how many candidates the planner left out, and
    the scene's criteria. A scene that no longer loads gives a plan without targets."""
    from bench.report.data import rig_of_run, scene_of_run

    scene, why = scene_of_run(dict(run))
    out: dict = {"frames": [], "outlines": [], "left_out": None, "left_out_at": [], "left_out_why": {},
                 "criteria": {}, "scene_name": None, "region": None, "error": why}
    if scene is None:
        return out
    out["scene_name"] = scene.name
    out["region"] = scene.region.kind
    crit = scene.criteria
    out["criteria"] = {k: _num(getattr(crit, k, None)) for k in
                       ("max_urad", "rms_urad", "p9973_urad", "max_rotation_urad",
                        "max_frame_time_s")} if crit is not None else {}
    try:
        from bench.scene.config import load_rig
        from bench.scene.planner import make_plan

        rig = rig_of_run(dict(run))
        if rig is None:
            rig = load_rig(None)
        plan = make_plan(scene, rig)
    except Exception as exc:  # noqa: BLE001 - the page shows the frames without the plan
        out["error"] = f"{type(exc).__name__}: {exc}"
        return out
    out["frames"] = [[f.repeat, f.index, f.kind, round(f.ew * _DEG, 5), round(f.ns * _DEG, 5)]
                     for f in plan.frames]
    out["left_out"] = int(plan.left_out)
    out["left_out_at"] = [[round(e * _DEG, 5), round(n * _DEG, 5)] for e, n in plan.left_out_at]
    out["left_out_why"] = {str(k): int(v) for k, v in dict(plan.left_out_why).items()}
    outlines = []
    if scene.region.kind == "full_disk":
        from bench.scene import coverage

        outlines += [{"name": "Earth disk (limb)", "xy": r}
                     for r in _rings(coverage.earth_disk(n=180, mounting=plan.mounting))]
    elif scene.region.kind != "point":
        outlines += [{"name": f"{scene.region.kind} outline", "xy": r} for r in _rings(plan.region)]
    out["outlines"] = outlines
    return out


def run_header(run: Mapping) -> dict:
    """The page's header of a run-log runs row (texts are plain strings: the page escapes)."""
    from pathlib import Path

    rig_path = run.get("rig_path")
    return {"id": int(run["id"]), "scene_path": str(run.get("scene_path") or ""),
            "rig": Path(str(rig_path)).stem if rig_path else "sim (built in)",
            "label": run.get("label"), "planned": int(run.get("planned_frames") or 0),
            "start": _num(run.get("start")), "stop": _num(run.get("stop")),
            "status": str(run.get("status") or ""), "reason": run.get("reason")}


class LiveState:
    """One run's view; changed only by :meth:`apply` (callers hold the channel's lock)."""

    def __init__(self) -> None:
        self.run: dict | None = None
        self.plan: dict | None = None
        self.state = "preparing"
        self.frames: dict[tuple[int, int], dict] = {}  # (repeat, idx) -> frame view, log order
        self.latest: dict | None = None
        self.events: list[dict] = []
        self.events_total = 0
        self.finished: dict | None = None
        self.dropped = 0          # updates the run's display dropped before serialising
        self.seq = 0              # the last update applied

    def apply(self, u: dict) -> None:
        t = u["type"]
        if t == "run":
            self.run, self.plan = u["run"], u.get("plan") or self.plan  # a plan may come first
        elif t == "plan":
            self.plan = u["plan"]
        elif t == "state":
            self.state = u["state"]
        elif t == "frames":
            for f in u["frames"]:
                self.frames[(f["r"], f["i"])] = f
            if u["frames"]:
                self.latest = u["frames"][-1]
        elif t == "events":
            self.events.extend(u["events"])
            self.events_total += len(u["events"])
            del self.events[:-MAX_EVENTS]
        elif t == "finished":
            self.finished = u["finished"]
            self.state = "finished"
        elif t == "dropped":
            self.dropped = u["dropped"]
        elif t == "reset":  # the whole view again (a display that dropped events re-read the log)
            self.frames = {(f["r"], f["i"]): f for f in u["frames"]}
            self.latest = u["frames"][-1] if u["frames"] else None
            self.events = list(u["events"])[-MAX_EVENTS:]
            self.events_total = len(u["events"])
        else:  # pragma: no cover - a bug in a producer
            raise ValueError(f"unknown update type {t!r}")
        self.seq = u.get("seq", self.seq)

    def snapshot(self) -> dict:
        return {"type": "snapshot", "seq": self.seq, "run": self.run, "plan": self.plan,
                "state": self.state, "frames": list(self.frames.values()), "latest": self.latest,
                "events": self.events, "events_total": self.events_total,
                "finished": self.finished, "dropped": self.dropped}


def event_view(kind: str, text: str, t: float | None, wall: float | None = None) -> dict:
    return {"kind": kind, "text": text, "t": _num(t), "w": _num(time.time() if wall is None else wall)}


def finished_view(*, status: str, reason: str | None, verdict: Mapping | None,
                  frames_logged: int, frames_planned: int, line: str | None = None,
                  dropped: int | None = None) -> dict:
    return {"status": status, "reason": reason, "verdict": dict(verdict) if verdict else None,
            "frames_logged": int(frames_logged), "frames_planned": int(frames_planned),
            "line": line, "dropped": dropped,
            "reports": ["index.html", "summary.json", "frames.csv"]}


def updates_of_event(event, run_row_of, plan_of=plan_view) -> Iterable[dict]:
    """The updates one engine event makes (``run_row_of(run_id, log_path)`` reads the run's
    row from its log; ``plan_of(row)`` is the plan for the map, or None when it comes later
    as a ``plan`` update). Runs on the sender thread, never on the engine's."""
    from bench.run import events as ev

    if isinstance(event, ev.FrameCompared):
        yield {"type": "frames", "frames": [frame_view(event.record)]}
    elif isinstance(event, ev.StateChanged):
        new = str(event.new)
        yield {"type": "state", "state": "finished" if new in FINAL_STATES else new}
    elif isinstance(event, ev.RunStarted):
        row = run_row_of(event.run_id, event.log_path)
        yield {"type": "run", "run": run_header(row) | {"log_path": event.log_path,
                                                         "resumed": event.resumed,
                                                         "logged_before": event.logged_before},
               "plan": plan_of(row)}
    elif isinstance(event, ev.Finished):
        r = event.result
        yield {"type": "finished", "finished": finished_view(
            status=r.status, reason=r.reason, verdict=r.verdict.to_dict(),
            frames_logged=r.frames_logged, frames_planned=r.frames_planned, line=r.line())}
    else:
        kind = ev.log_kind(event)
        if kind is not None:
            yield {"type": "events", "events": [event_view(kind, event.message or "", event.t)]}
