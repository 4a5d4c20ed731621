"""Reports of a logged run: summary.json, frames.csv, PNG plots and one index.html.

The report answers "which frames failed, and why": every frame is judged against each
per-frame criterion (``max_urad``, ``max_rotation_urad``, ``max_frame_time_s``) by
:func:`bench.analysis.verdict.judge_frames`, the one function the CSV, the page and the pytest plugin
use; RMS and the 99.73rd percentile stay run-level.

Files (format :data:`FORMAT`; summary.json has ``"format": 2`` and frames.csv starts with the
line ``# scanbench frames.csv format 2 ...``, read it with :func:`read_frames_csv`):
  summary.json  run, rig, scene, statistics, run verdict, per-frame verdict summary (failing
                count and first ids), event counts, files
  frames.csv    one row per logged frame: per-criterion verdicts, then every logged value;
                every column name ends in its unit (rad, deg, urad = µrad, s, counts,
                steps, km, unitvec = a unit vector's component), angles in degrees beside
                radians; ``frame_id`` is ``repeat/index``
Plots (matplotlib, Agg backend, imported only when a plot is asked for):
  quiver     pointing-error arrows over the field (E/W, N/S components, µrad)
  time       pointing error against scan time, with the criteria limits and resume marks
  histogram  distribution of the judged pointing error, with the limits and max / RMS / 99.73 %
  trace      targets, encoder and truth positions with the errors magnified at a stated
             scale, the region (Earth disk, sector, box) outline, in scan angles (deg)
Only what was asked is computed: statistics the scene's criteria do not need are not
computed, a plot not asked for is not drawn, ground errors only for geostationary scenes.
"""
from __future__ import annotations

import csv
import datetime as _dt
import html
import json
import math
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from bench.analysis.compare import ENCODER_CURVE_NOTE, pointing_source, summarize
from bench.errors import InputError
from bench.store.runlog import RunLog, RunLogError
from bench.analysis.verdict import (FAIL, FRAME_CRITERIA, NA, PASS, FrameVerdicts, Verdict, judge,
                           judge_frames, needed_statistics)

FORMAT = 2  # of summary.json and frames.csv (1: the run log's column names, no units)
PLOTS = ("quiver", "time", "histogram", "trace")
MAX_HTML_EVENTS = 500  # events listed in index.html
MAX_HTML_FRAMES = 1000  # frame-verdict rows in index.html (every frame is in frames.csv)
OFF_SCALE = 4.0  # a limit more than this many times the largest error is noted, not drawn
_DEG = 180.0 / math.pi
CSV_HEADER = (f"# scanbench frames.csv format {FORMAT}: one row per logged frame; units in the "
              "column names (rad, deg, urad = microradian, s, counts, steps, km, unitvec = unit-"
              "vector component); check_* columns: pass, fail, n/a (criterion does not apply), "
              "empty (criterion not set)")

# What "encoders vs target" means, said on the page next to the statistics and the plots.


def scene_of_run(run: dict):
    """The run's scene rebuilt from the text stored in the log, read as if it were still at
    its path (so a relative ``[mirror] calibration`` is found): (scene, None), or (None, why
    it no longer loads)."""
    from bench.scene.config import scene_from_text

    try:
        return scene_from_text(run["scene_text"], run["scene_path"]), None
    except InputError as exc:
        return None, str(exc)


def rig_of_run(run: dict):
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


def parse_plots(text: str | None) -> tuple[str, ...]:
    """Comma-separated plot names -> tuple; '' or 'none' -> (); None -> all."""
    if text is None:
        return PLOTS
    names = tuple(p.strip() for p in text.split(",") if p.strip())
    if names in ((), ("none",)):
        return ()
    bad = [p for p in names if p not in PLOTS]
    if bad:
        raise InputError(f"unknown plot {bad[0]!r}; choose from {', '.join(PLOTS)} (comma-separated)",
                         "--plots")
    return names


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
    scene: object | None
    scene_error: str | None
    rig: object | None
    summary: dict
    verdict: Verdict
    frame_verdicts: FrameVerdicts
    resumes: list = field(default_factory=list)  # frame index of the first frame after each resume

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
                      judge_frames(frames, criteria, resumed), _resumes(frames, events))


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


def write_report(log: RunLog, run_id: int, out_dir, *, plots: Sequence[str] = PLOTS) -> dict:
    """Write the report of run ``run_id`` into ``out_dir``; returns the summary dict written."""
    data = collect(log, run_id)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the report folder: {exc.strerror}", str(out)) from None
    run, scene = data.run, data.scene
    files = {"summary": "summary.json", "frames": "frames.csv"}
    write_frames_csv(out / "frames.csv", data)
    drawn, captions = {}, {}
    if plots and data.frames:
        drawn, captions = _plots(out, data, plots)
    files.update(drawn)
    cal = calibration_of_run(run, scene)
    doc = {
        "format": FORMAT,
        "run": {k: run[k] for k in ("id", "scene_path", "scene_hash", "rig_path", "label",
                                     "planned_frames", "start", "stop", "status", "reason",
                                     "versions")}
               | {"start_utc": utc(run["start"]), "stop_utc": utc(run["stop"])},
        "rig": {"name": data.rig_name(), "path": run["rig_path"],
                "simulated": None if data.rig is None else bool(data.rig.simulated),
                "truth_sensor": None if data.rig is None else data.rig.truth is not None},
        "scene": None if scene is None else {"name": scene.name, "description": scene.description,
                                             "mirror": scene.mirror_mode, "calibration": cal,
                                             "region": scene.region.kind, "pattern": scene.pattern,
                                             "settle": scene.settle.kind, "repeats": scene.repeats},
        "summary": data.summary,
        "verdict": data.verdict.to_dict(),
        "frame_verdicts": data.frame_verdicts.to_dict(),
        "events": dict(Counter(e["kind"] for e in data.events)),
        "files": files,
    }
    (out / "summary.json").write_text(json.dumps(doc, indent=2, default=_json_default) + "\n",
                                      encoding="utf-8")
    (out / "index.html").write_text(_html(doc, data, drawn, captions), encoding="utf-8")
    return doc


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


# -- frames.csv -------------------------------------------------------------------------------

def _v(name):
    return lambda f, fv: f.get(name)


def _deg(name):
    return lambda f, fv: None if f.get(name) is None else f[name] * _DEG


def _check(name):
    def get(f, fv):
        c = fv.check(name)
        return "" if c is None else c.result
    return get


# frames.csv columns: (name with its unit, value from (run-log frame, FrameVerdict))
CSV_COLUMNS: tuple = (
    ("frame_id", lambda f, fv: fv.id), ("repeat", _v("repeat")), ("idx", _v("idx")),
    ("kind", _v("kind")),
    ("verdict", lambda f, fv: fv.result),
    *((f"check_{n}", _check(n)) for n in FRAME_CRITERIA),
    ("failed", lambda f, fv: "; ".join(fv.failures())),
    ("target_ew_rad", _v("target_ew")), ("target_ew_deg", _deg("target_ew")),
    ("target_ns_rad", _v("target_ns")), ("target_ns_deg", _deg("target_ns")),
    ("cmd_beta_rad", _v("cmd_beta")), ("cmd_beta_deg", _deg("cmd_beta")),
    ("cmd_alpha_rad", _v("cmd_alpha")), ("cmd_alpha_deg", _deg("cmd_alpha")),
    ("cmd_ns_steps", _v("cmd_steps_ns")), ("cmd_ew_steps", _v("cmd_steps_ew")),
    ("enc_ns_counts", _v("enc_counts_ns")), ("enc_ew_counts", _v("enc_counts_ew")),
    ("enc_beta_rad", _v("enc_beta")), ("enc_beta_deg", _deg("enc_beta")),
    ("enc_alpha_rad", _v("enc_alpha")), ("enc_alpha_deg", _deg("enc_alpha")),
    ("truth_ew_rad", _v("truth_ew")), ("truth_ew_deg", _deg("truth_ew")),
    ("truth_ns_rad", _v("truth_ns")), ("truth_ns_deg", _deg("truth_ns")),
    *((f"{w}_los_{c}_unitvec", _v(f"{w}_los_{c}")) for w in ("pred", "enc", "meas") for c in "xyz"),
    *((n, _v(n)) for n in ("enc_err_urad", "enc_err_ew_urad", "enc_err_ns_urad",
                           "truth_err_urad", "truth_err_ew_urad", "truth_err_ns_urad",
                           "enc_ground_km", "truth_ground_km", "rotation_err_urad")),
    ("lost_ns_counts", _v("lost_steps_ns")), ("lost_ew_counts", _v("lost_steps_ew")),
    ("frame_time_s", lambda f, fv: fv.time_s),
    ("frame_role", lambda f, fv: "step" if fv.step else "slew"),
    ("settle_s", _v("settle_s")), ("settle_ok", _v("settle_ok")),
    ("t_start_s", _v("t_start")), ("t_moved_s", _v("t_moved")), ("t_read_s", _v("t_read")),
    ("wall_time_unix_s", _v("wall_time")), ("wall_time_utc", lambda f, fv: utc(f.get("wall_time"))),
)
CSV_COLUMN_NAMES = tuple(n for n, _ in CSV_COLUMNS)


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ""
    return str(v)


def write_frames_csv(path: Path, data: ReportData) -> None:
    """frames.csv (format :data:`FORMAT`): the header comment line, then the columns."""
    with open(path, "w", newline="", encoding="utf-8") as fh:
        fh.write(CSV_HEADER + "\n")
        w = csv.writer(fh)
        w.writerow(CSV_COLUMN_NAMES)
        for f, fv in zip(data.frames, data.frame_verdicts.frames):
            w.writerow([_cell(get(f, fv)) for _, get in CSV_COLUMNS])


def read_frames_csv(path) -> list[dict]:
    """Rows of a report's frames.csv as dicts of strings; InputError if it is not format
    :data:`FORMAT` (acceptance scripts: check the format before reading columns)."""
    with open(path, newline="", encoding="utf-8") as fh:
        first = fh.readline()
        m = re.match(r"# scanbench frames\.csv format (\d+)", first)
        if m is None or int(m.group(1)) != FORMAT:
            got = "no format line" if m is None else f"format {m.group(1)}"
            raise InputError(f"not a format-{FORMAT} frames.csv ({got})", str(path))
        return list(csv.DictReader(fh))


# -- plots ------------------------------------------------------------------------------------

def _col(frames, name) -> np.ndarray:
    return np.array([np.nan if f.get(name) is None else f[name] for f in frames], dtype=float)


def _scan_time(frames) -> np.ndarray:
    """Scan time at each frame's read: the sum of frame times (s, rig clock), so it carries
    on across a resume, where the new process's rig clock starts again."""
    return np.nancumsum(_col(frames, "t_read") - _col(frames, "t_start"))


def resume_times(data: ReportData) -> list[float]:
    """Scan time (as on the time plot's axis) at which each resume carried on."""
    t = _scan_time(data.frames)
    return [float(t[i - 1]) if i > 0 else 0.0 for i in data.resumes]


def _legend_outside(ax, **kw):
    """The legend to the right of the axes: it never covers data."""
    return ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
                     fontsize=8, **kw)


# run-level pointing limits drawn beside max_urad: criterion -> (label, line style)
_POINTING_LIMITS = (("max_urad", "each frame", "-"),
                    ("rms_urad", "whole run", "--"),
                    ("p9973_urad", "whole run", "-."))


def _limits(data: ReportData, top: float, axis: str, ax, draw) -> list[str]:
    """Draw the pointing criteria's limits with ``draw(value, label, style)``; a limit far
    beyond the data (OFF_SCALE x the largest error) is noted in the corner instead. Returns
    the notes."""
    crit = data.criteria
    notes = []
    for name, scope, style in _POINTING_LIMITS:
        v = getattr(crit, name, None) if crit is not None else None
        if v is None:
            continue
        if top > 0 and v > OFF_SCALE * top:
            notes.append(f"{name} limit {v:g} µrad: off the scale")
        else:
            draw(float(v), f"{name} limit {v:g} µrad ({scope})", style)
    if notes:
        ax.text(0.99 if axis == "y" else 0.01, 0.98, "\n".join(notes), transform=ax.transAxes,
                ha="right" if axis == "y" else "left", va="top", fontsize=8, color="tab:red",
                gid="off-scale-limits")
    return notes


def _over(data: ReportData, name: str) -> np.ndarray:
    """Which frames fail the per-frame criterion ``name``."""
    return np.array([getattr(fv.check(name), "result", None) == FAIL
                     for fv in data.frame_verdicts.frames], dtype=bool)


def _one_limit(ax, name: str, value, top: float, unit: str, gid_note: str) -> str | None:
    """A per-frame limit as a red line on ``ax`` (or a note when far beyond the data)."""
    if value is None:
        return None
    if top > 0 and value > OFF_SCALE * top:
        note = f"{name} limit {value:g} {unit}: off the scale"
        ax.text(0.99, 0.98, note, transform=ax.transAxes, ha="right", va="top", fontsize=8,
                color="tab:red", gid=gid_note)
        return note
    ax.axhline(value, color="tab:red", ls="-", lw=1.0, label=f"{name} limit {value:g} {unit} (each frame)",
               gid=f"limit:{name}")
    return None


def figure_time(plt, data: ReportData):
    """Pointing error, image-rotation error and time per frame against scan time, each with
    its criterion's limit: returns (figure, caption)."""
    frames, src = data.frames, data.source
    crit = data.criteria
    fig, (ax, ax_rot, ax_t) = plt.subplots(3, 1, sharex=True, figsize=(10, 8),
                                           gridspec_kw={"height_ratios": [2.2, 1, 1]})
    t = _scan_time(frames)
    enc = _col(frames, "enc_err_urad")
    ax.plot(t, enc, ".-", ms=3, lw=0.6, color="tab:blue", label="encoders vs target (model)")
    judged = enc
    if src == "truth":
        judged = _col(frames, "truth_err_urad")
        ax.plot(t, judged, ".-", ms=3, lw=0.6, color="tab:orange",
                label="truth sensor vs target (judged)")
    bad = _over(data, "max_urad")
    if bad.any():
        ax.plot(t[bad], judged[bad], "o", ms=8, mfc="none", mec="tab:red", mew=1.2,
                label=f"over max_urad ({int(bad.sum())} frames)", gid="failing-frames")
    top = float(np.nanmax(np.concatenate([enc, judged]))) if np.isfinite(judged).any() else 0.0
    notes = _limits(data, top, "y", ax, lambda v, label, style: ax.axhline(
        v, color="tab:red", ls=style, lw=1.0, label=label, gid=f"limit:{label.split()[0]}"))
    ax.set_ylabel("pointing error (µrad)")
    ax.set_title("Pointing error, image rotation and time per frame against scan time")
    # image-rotation error
    rot = np.abs(_col(frames, "rotation_err_urad"))
    ax_rot.plot(t, rot, ".-", ms=3, lw=0.6, color="tab:green", label="image-rotation error")
    bad = _over(data, "max_rotation_urad")
    if bad.any():
        ax_rot.plot(t[bad], rot[bad], "o", ms=8, mfc="none", mec="tab:red", mew=1.2,
                    label=f"over max_rotation_urad ({int(bad.sum())})", gid="failing:max_rotation_urad")
    top = float(np.nanmax(rot)) if np.isfinite(rot).any() else 0.0
    note = _one_limit(ax_rot, "max_rotation_urad", getattr(crit, "max_rotation_urad", None), top,
                      "µrad", "off-scale:max_rotation_urad")
    notes += [note] if note else []
    ax_rot.set_ylabel("rotation (µrad)")
    # time per frame: frame steps are judged, approach slews are not
    ft = np.array([np.nan if fv.time_s is None else fv.time_s for fv in data.frame_verdicts.frames])
    judged_t = np.array([getattr(fv.check("max_frame_time_s"), "result", PASS) != NA
                         for fv in data.frame_verdicts.frames], dtype=bool)
    ax_t.plot(t[judged_t], ft[judged_t], ".", ms=4, color="tab:blue", label="frame steps (judged)",
              gid="times:judged")
    if (~judged_t).any():
        ax_t.plot(t[~judged_t], ft[~judged_t], "^", ms=5, color="0.5",
                  label="approach slews (not judged)", gid="times:slews")
    bad = _over(data, "max_frame_time_s")
    if bad.any():
        ax_t.plot(t[bad], ft[bad], "o", ms=8, mfc="none", mec="tab:red", mew=1.2,
                  label=f"over max_frame_time_s ({int(bad.sum())})", gid="failing:max_frame_time_s")
    top = float(np.nanmax(ft)) if np.isfinite(ft).any() else 0.0
    note = _one_limit(ax_t, "max_frame_time_s", getattr(crit, "max_frame_time_s", None), top, "s",
                      "off-scale:max_frame_time_s")
    notes += [note] if note else []
    ax_t.set_ylabel("frame time (s)")
    ax_t.set_xlabel("scan time (s, rig clock; sum of frame times)")
    for a in (ax, ax_rot, ax_t):
        for i, x in enumerate(resume_times(data)):
            a.axvline(x, color="tab:purple", ls=":", lw=1.2, gid="resume",
                      label="run resumed" if i == 0 else None)
        a.margins(y=0.12)
        a.set_ylim(bottom=0)
        a.grid(alpha=0.3)
        _legend_outside(a)
    who = "truth sensor" if src == "truth" else "encoders"
    cap = (f"Each frame's pointing error (top: the {who} against the target, which the verdict judges"
           + ("; the encoders against the target, through the model, beside it" if src == "truth" else "")
           + "), image-rotation error (middle) and time (bottom) against scan time, the sum of frame "
             "times, so it carries on across a resume. ")
    cap += ("Red lines are the criteria limits (solid: per-frame max_urad, max_rotation_urad and "
            "max_frame_time_s; dashed: the run-level RMS and 99.73 % limits"
            + ("; " + "; ".join(notes) if notes else "")
            + "), ringed points are over a per-frame limit, grey triangles are approach slews "
              "(not judged on time)"
            + (" and dotted vertical lines mark where the run was resumed." if data.resumes else "."))
    return fig, cap


def figure_histogram(plt, data: ReportData):
    """Distribution of the judged pointing error with limits and statistics: (figure, caption)."""
    frames, src = data.frames, data.source
    pre = "truth_err" if src == "truth" else "enc_err"
    fig, ax = plt.subplots(figsize=(9, 4))
    e = _col(frames, f"{pre}_urad")
    e = np.abs(e[np.isfinite(e)])
    ax.hist(e, bins=max(10, min(60, int(math.sqrt(max(e.size, 1))) * 2)), color="tab:blue",
            alpha=0.8, label=f"frames ({e.size})")
    p = data.summary["pointing_urad"]
    for key, name, style in (("rms", "RMS", "--"), ("p9973", "99.73 %", "-."), ("max", "max", ":")):
        if p.get(key) is not None:
            ax.axvline(p[key], color="k", ls=style, lw=1.0, label=f"measured {name} {p[key]:.3g} µrad",
                       gid=f"stat:{key}")
    top = float(e.max()) if e.size else 0.0
    notes = _limits(data, top, "x", ax, lambda v, label, style: ax.axvline(
        v, color="tab:red", ls=style, lw=1.2, label=label, gid=f"limit:{label.split()[0]}"))
    ax.set_xlabel(f"{src} pointing error (µrad)")
    ax.set_ylabel("frames")
    ax.set_title("Pointing-error histogram")
    _legend_outside(ax)
    cap = (f"How many frames had each {src} pointing error (what the verdict judges), with the "
           f"measured RMS, 99.73rd percentile and maximum in black and the scene's limits in red"
           + (f" ({'; '.join(notes)})" if notes else "") + ". "
           "Every frame must be under the max_urad limit; the RMS and 99.73 % limits judge the "
           "run as a whole.")
    return fig, cap


def _nice_scale(x: float) -> float:
    """The largest 1-2-5 number <= x (at least 1)."""
    if not (x > 1):
        return 1.0
    d = 10.0 ** math.floor(math.log10(x))
    return max(m * d for m in (1, 2, 5) if m * d <= x)


def figure_trace(plt, data: ReportData):
    """Targets, encoder and truth positions (errors magnified), region outline: (figure, caption)."""
    frames, scene = data.frames, data.scene
    fig, ax = plt.subplots(figsize=(9, 7))
    tx, ty = _col(frames, "target_ew") * _DEG, _col(frames, "target_ns") * _DEG
    comps = {"enc": (_col(frames, "enc_err_ew_urad"), _col(frames, "enc_err_ns_urad"))}
    if data.source == "truth":
        comps["truth"] = (_col(frames, "truth_err_ew_urad"), _col(frames, "truth_err_ns_urad"))
    e_max = max((float(np.nanmax(np.hypot(u, v))) for u, v in comps.values()
                 if np.isfinite(np.hypot(u, v)).any()), default=0.0)
    size_deg = (min(scene.frame_ew, scene.frame_ns) * _DEG) if scene is not None else 1.0
    # the largest error drawn as about a third of a frame
    scale = _nice_scale(0.35 * size_deg / (e_max * 1e-6 * _DEG)) if e_max > 0 else 1.0
    outline = _outline(ax, data)
    if scene is not None:
        _scan_lines(ax, frames, scene)
    ax.plot(tx, ty, "-", color="0.6", lw=0.6, label="scan order")
    ax.plot(tx, ty, "o", ms=3.5, color="tab:blue", label="targets (frame centres)", gid="targets")
    styles = {"enc": ("x", "tab:red", "encoders (through the model)"),
              "truth": ("+", "tab:orange", "truth sensor")}
    for key, (u, v) in comps.items():
        mx, my = tx + scale * u * 1e-6 * _DEG, ty + scale * v * 1e-6 * _DEG
        marker, color, label = styles[key]
        segs = np.column_stack([tx, mx, np.full_like(tx, np.nan)]).ravel()
        segy = np.column_stack([ty, my, np.full_like(ty, np.nan)]).ravel()
        ax.plot(segs, segy, "-", color=color, lw=0.7, alpha=0.8)
        ax.plot(mx, my, marker, ms=5, color=color, label=f"{label}, error ×{scale:g}", gid=f"pos:{key}")
    if scene is not None and scene.region.kind != "full_disk":
        # zoom on the frames, the measured positions and the region (not the model's lines)
        pts = [np.column_stack([tx, ty])] + [np.column_stack(line.get_data()) for line in ax.get_lines()
                                            if str(line.get_gid()).startswith(("pos:", "outline:"))]
        xy = np.concatenate(pts).astype(float)
        xy = xy[np.isfinite(xy).all(axis=1)]
        if xy.size:
            (x0, y0), (x1, y1) = xy.min(axis=0), xy.max(axis=0)
            pad = 0.1 * max(x1 - x0, y1 - y0, size_deg)
            ax.set_xlim(x0 - pad, x1 + pad)
            ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_xlabel("E/W scan angle (deg)")
    ax.set_ylabel("N/S scan angle (deg)")
    ax.set_title(f"Scan trace: targets and measured positions, errors magnified ×{scale:g}")
    ax.set_aspect("equal", adjustable="box" if ax.get_autoscale_on() is False else "datalim")
    ax.grid(alpha=0.3)
    _legend_outside(ax)
    who = "encoders' (red ×) and truth sensor's (orange +)" if "truth" in comps else "encoders' (red ×)"
    cap = (f"Each target (blue) in scan order, in optical scan angles, with the {who} positions "
           f"drawn at {scale:g} times their distance from the target, so a {e_max:.3g} µrad error "
           f"shows as {scale * e_max * 1e-6 * _DEG:.2g}°. "
           + (f"The dashed outline is {outline}; " if outline else "")
           + "green lines are the mirror model's E/W scan lines through each row.")
    return fig, cap


def _outline(ax, data: ReportData) -> str | None:
    """Draw the Earth disk and the scene's region (dashed); returns what was drawn, or None."""
    scene = data.scene
    if scene is None:
        return None
    from bench.scene import coverage
    from bench.scene.planner import region_geometry

    drawn = []
    if scene.region.kind == "full_disk":  # a sector's plot is zoomed on the sector
        disk = coverage.earth_disk(n=360, mounting=data.mounting)
        x, y = np.asarray(disk.exterior.coords).T * _DEG
        ax.plot(x, y, "--", color="tab:cyan", lw=1.0, label="Earth disk (limb)", gid="outline:earth")
        drawn.append("the Earth's limb seen from the satellite")
    kind = scene.region.kind
    if kind not in ("full_disk", "point"):  # a point is its target
        try:
            geom = region_geometry(scene, data.mounting)
        except InputError:
            geom = None
        if geom is not None:
            if kind in ("box", "sector"):
                x, y = np.asarray(geom.exterior.coords).T * _DEG
            else:  # a grid: its bounding box
                x0, y0, x1, y1 = (b * _DEG for b in geom.bounds)
                x, y = np.array([x0, x1, x1, x0, x0]), np.array([y0, y0, y1, y1, y0])
            ax.plot(x, y, "--", color="tab:purple", lw=1.0, label=f"{kind} outline",
                    gid=f"outline:{kind}")
            drawn.append(f"the {kind} outline")
    return " and ".join(drawn) or None


def _scan_lines(ax, frames, scene) -> None:
    """The model's E/W scan lines (fixed β, α swept) through each N/S row of frames."""
    beta, alpha = _col(frames, "cmd_beta"), _col(frames, "cmd_alpha")
    ok = np.isfinite(beta) & np.isfinite(alpha)
    if not ok.any():
        return
    a_lo, a_hi = np.min(alpha[ok]), np.max(alpha[ok])
    pad = 0.1 * max(a_hi - a_lo, 1e-3)
    a = np.linspace(a_lo - pad, a_hi + pad, 121)
    # one scan line per row of frames (frames of a row share their N/S target), at the
    # row's mean β: what an E/W sweep at fixed β draws (the paper's figures)
    tns = np.round(_col(frames, "target_ns")[ok], 9)
    _levels, inv = np.unique(tns, return_inverse=True)
    rows = np.bincount(inv, weights=beta[ok]) / np.bincount(inv)
    if rows.size > 40:  # draw at most 40 scan lines, evenly chosen
        rows = rows[np.linspace(0, rows.size - 1, 40).astype(int)]
    fw = scene.mirror.forward(np.broadcast_to(rows[:, None], (rows.size, a.size)),
                              np.broadcast_to(a[None, :], (rows.size, a.size)))
    ew, ns = np.asarray(fw.ew, dtype=float) * _DEG, np.asarray(fw.ns, dtype=float) * _DEG
    for i in range(rows.size):
        good = np.isfinite(ew[i]) & np.isfinite(ns[i])
        ax.plot(ew[i, good], ns[i, good], "-", color="tab:green", lw=0.5, alpha=0.5,
                label=f"model E/W scan lines ({scene.mirror_mode})" if i == 0 else None)


def figure_quiver(plt, data: ReportData):
    """Pointing-error arrows over the field: (figure, caption)."""
    frames, src = data.frames, data.source
    pre = "truth_err" if src == "truth" else "enc_err"
    fig, ax = plt.subplots(figsize=(7, 6))
    x, y = _col(frames, "target_ew") * _DEG, _col(frames, "target_ns") * _DEG
    u, v = _col(frames, f"{pre}_ew_urad"), _col(frames, f"{pre}_ns_urad")
    tot = _col(frames, f"{pre}_urad")
    q = ax.quiver(x, y, u, v, tot, cmap="viridis", angles="xy")
    fig.colorbar(q, ax=ax, label=f"{src} pointing error (µrad)")
    mx = float(np.nanmax(np.hypot(u, v))) if np.isfinite(np.hypot(u, v)).any() else 0.0
    ax.quiverkey(q, 0.85, 1.03, mx if mx > 0 else 1.0, f"{mx:.3g} µrad", labelpos="E")
    ax.set_xlabel("E/W scan angle (deg)")
    ax.set_ylabel("N/S scan angle (deg)")
    ax.set_title("Pointing-error arrows over the field", pad=22)
    ax.set_aspect("equal", adjustable="datalim")
    cap = (f"An arrow at each target shows the {src} pointing error's E/W and N/S components "
           f"(the key above gives the length of {mx:.3g} µrad), coloured by its size. "
           "A pattern across the field (all arrows one way, a rotation, growth towards an edge) "
           "points at a misalignment the mirror model does not know.")
    return fig, cap


FIGURES = {"quiver": (figure_quiver, "quiver.png"), "time": (figure_time, "error_time.png"),
           "histogram": (figure_histogram, "histogram.png"), "trace": (figure_trace, "trace.png")}


def _plots(out: Path, data: ReportData, plots) -> tuple[dict, dict]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    drawn, captions = {}, {}
    try:
        for name in PLOTS:  # in a fixed order, whatever order they were asked in
            if name not in plots:
                continue
            build, fname = FIGURES[name]
            fig, captions[name] = build(plt, data)
            drawn[name] = _save(fig, out / fname)
            plt.close(fig)
    finally:
        plt.close("all")
    return drawn, captions


def _save(fig, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")  # legends outside the axes stay in
    return path.name


# -- index.html -------------------------------------------------------------------------------

def _fmt(v, unit="") -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.4g}{unit}"
    return f"{v}{unit}"


def _stat_rows(s: dict) -> list[tuple[str, str, dict]]:
    """(row name, unit, statistics) for the statistics table: readable names, each once."""
    src = s["source"]
    judged = "truth sensor vs target" if src == "truth" else "encoders vs target (through the model)"
    rows = [(f"Pointing error, {judged} (judged)", "µrad", s.get("pointing_urad")),
            ("\u2003E/W component", "µrad", s.get("pointing_ew_urad")),
            ("\u2003N/S component", "µrad", s.get("pointing_ns_urad"))]
    if src == "truth":  # else the encoders' row is the judged row above
        rows.append(("Pointing error, encoders vs target (through the model)", "µrad",
                     s.get("encoder_urad")))
    rows.append(("Image-rotation error", "µrad", s.get("rotation_urad")))
    if "ground_km" in s:
        rows.append((f"Ground distance at the Earth point ({src})", "km", s["ground_km"]))
    return [r for r in rows if r[2] is not None]


def _html(doc: dict, data: ReportData, drawn: dict, captions: dict) -> str:
    e = html.escape
    run, s, v = doc["run"], doc["summary"], doc["verdict"]
    scene = data.scene
    stats = "".join(
        f"<tr><th scope=row>{e(name)}</th><td>{e(unit)}</td>" + "".join(
            f"<td>{e(_fmt(st.get(k)))}</td>" for k in ("n", "max", "rms", "p9973")) + "</tr>"
        for name, unit, st in _stat_rows(s))
    ft, sl = s.get("frame_time_s") or {}, s.get("slew_s") or {}
    times = "".join(
        f"<tr><th scope=row>{e(name)}</th><td>{e(_fmt(st.get('n')))}</td>"
        f"<td>{e(_fmt(st.get('max')))}</td><td>{e(_fmt(st.get('mean')))}</td></tr>"
        for name, st in (("Time per frame step (judged by max_frame_time_s)", ft),
                         ("Approach slews (first frame, space looks, after a resume)", sl)))
    checks = "".join(f"<li class={'ok' if c['passed'] else 'bad'}>{e(c['text'])}</li>"
                     for c in v["checks"]) or "<li>no criteria in the scene</li>"
    reasons = "".join(f"<li>{e(r)}</li>" for r in v["reasons"])
    ev = "".join(f"<tr><td>{e(_fmt(x['t']))}</td><td>{e(x['kind'])}</td><td>{e(x['message'])}</td></tr>"
                 for x in data.events[:MAX_HTML_EVENTS])
    if len(data.events) > MAX_HTML_EVENTS:  # the page stays readable; the log keeps every one
        ev += (f"<tr><td></td><td></td><td>... and {len(data.events) - MAX_HTML_EVENTS} more events "
               f"in the run log (counts by kind in summary.json)</td></tr>")
    imgs = "".join(f'<figure id="plot-{e(k)}"><img src="{e(f)}" alt="{e(k)} plot">'
                   f"<figcaption>{e(captions.get(k, ''))}</figcaption></figure>"
                   for k, f in drawn.items())
    verdict = "PASS" if v["passed"] else "FAIL"
    name = scene.name if scene is not None else Path(str(run["scene_path"])).stem
    desc = scene.description if scene is not None else ""
    rig = data.rig
    rig_txt = f"<b>{e(data.rig_name())}</b>" + (f" <code>{e(str(run['rig_path']))}</code>"
                                                if run["rig_path"] else "")
    if rig is not None:
        rig_txt += (f" (simulated, seed {rig.seed}" if rig.simulated else " (real devices") + (
            f"; truth sensor {e(rig.truth.driver)})" if rig.truth is not None else "; no truth sensor)")
    truth = {"truth": "truth sensor vs target", "encoder": "encoders vs target (no truth-sensor data)"}
    stop = run["stop_utc"] or "not stopped (still running, or killed)"
    header = "".join(f"<tr><th scope=row>{k}</th><td>{val}</td></tr>" for k, val in (
        ("Scene", f"<b>{e(name)}</b> &mdash; {e(desc) if desc else '<i>no description</i>'}"),
        ("Scene file", f"<code>{e(str(run['scene_path']))}</code> (sha256 {e(run['scene_hash'][:12])}&hellip;)"),
        ("Rig", rig_txt),
        ("Mirror", e(data.mirror_text())),
        ("Judged on", e(truth.get(s["source"], s["source"]))),
        ("Start (UTC)", e(run["start_utc"] or "n/a")),
        ("Stop (UTC)", e(stop)),
        ("Status", f"<b>{e(run['status'])}</b>" + (f" &mdash; {e(run['reason'])}" if run["reason"] else "")),
        ("Frames", f"{s['frames']} of {run['planned_frames']} logged"
                   + ("; resumed before frame " + ", ".join(
                       data.frame_verdicts.frames[i].id if i < len(data.frames) else "(none after)"
                       for i in data.resumes) if data.resumes else "")),
        ("Software", e(", ".join(f"{k} {x}" for k, x in sorted(run["versions"].items())))),
    ))
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Run {run['id']} {e(name)}: {verdict}</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:75em}}td,th{{padding:2px 8px;border-bottom:1px solid #ddd;text-align:left}}
.ok{{color:#070}}.bad{{color:#a00}}.na{{color:#777}}tr.bad td{{background:#fee}}img{{max-width:100%}}figure{{margin:1em 0}}
figcaption{{max-width:60em}}td.num{{text-align:right}}</style></head><body>
<h1>Run {run['id']} &mdash; {e(name)} &mdash; <span class="{'ok' if v['passed'] else 'bad'}">{verdict}</span></h1>
<table id="header">{header}</table>
<h2>Criteria</h2><ul id="criteria">{checks}</ul>{('<h3>Reasons</h3><ul>' + reasons + '</ul>') if reasons else ''}
{_frames_html(data)}
<h2>Statistics</h2>
<table id="statistics"><tr><th></th><th>unit</th><th>n</th><th>max</th><th>RMS</th><th>99.73 %</th></tr>
{stats}</table>
<p><small>Statistics are of |error| over the logged frames; n/a: not computed (no criterion asks
for it) or no data.</small></p>
<p id="encoder-note">{e(ENCODER_CURVE_NOTE)}</p>
<table id="times"><tr><th>times (s, rig clock)</th><th>n</th><th>max</th><th>mean</th></tr>{times}</table>
<p>Scan time {e(_fmt(s.get('scan_time_s'), ' s'))} (sum of frame times); frames flagged by the settle rule: {s['settle_flagged']}.
Files: <a href="summary.json">summary.json</a>, <a href="frames.csv">frames.csv</a> (format {FORMAT}).</p>
<h2>Plots</h2>{imgs or '<p>none asked for</p>'}
<h2>Events</h2><table id="events"><tr><th>t (s)</th><th>kind</th><th>message</th></tr>{ev}</table>
</body></html>
"""


def _frames_html(data: ReportData) -> str:
    """The per-frame verdict section: counts per criterion and a table of the frames."""
    e = html.escape
    fvs = data.frame_verdicts
    limits = fvs.limits
    out = ['<h2>Frame verdicts</h2>']
    if data.scene is None:
        out.append("<p>The logged scene no longer loads: its per-frame criteria are unknown and "
                   "no frame is judged (every frame is listed without a verdict).</p>")
    elif not limits:
        out.append("<p>The scene sets no per-frame criterion (max_urad, max_rotation_urad, "
                   "max_frame_time_s); every frame is listed without a verdict.</p>")
    failing = fvs.failing
    out.append(f'<p id="frame-summary" class="{"bad" if failing else "ok"}">{e(fvs.line(first=20))}.</p>')
    if limits:
        out.append("<ul>" + "".join(
            f"<li>{e(n)} &le; {lim:g} {e(FRAME_CRITERIA[n][1])} ({e(FRAME_CRITERIA[n][0])}): "
            f"{c[PASS]} pass, {c[FAIL]} fail, {c[NA]} n/a</li>"
            for n, lim in limits.items() for c in (fvs.counts(n),)) + "</ul>")
    out.append("<p><small>Each frame is judged on the "
               f"{'truth-sensor' if fvs.source == 'truth' else 'encoder'} pointing error (as the run "
               "is); the time per frame (move + settle + read) only on frame steps: an approach slew "
               "(the first frame, to or from a space look, after a resume) is n/a for "
               "max_frame_time_s and reported apart. RMS and 99.73 % are judged on the whole run."
               "</small></p>")
    rows = list(zip(data.frames, fvs.frames))
    note = ""
    if len(rows) > MAX_HTML_FRAMES:
        rows = [r for r in rows if not r[1].passed][:MAX_HTML_FRAMES]
        note = (f"<p>{len(data.frames)} frames: only the failing ones are listed "
                f"(at most {MAX_HTML_FRAMES}); every frame is in frames.csv.</p>")
    heads = "".join(f"<th>{e(n)}</th>" for n in limits)
    body = []
    for f, fv in rows:
        ew = _fmt(None if f.get("target_ew") is None else f["target_ew"] * _DEG)
        ns = _fmt(None if f.get("target_ns") is None else f["target_ns"] * _DEG)
        cells = "".join(
            f'<td class="{ {PASS: "ok", FAIL: "bad"}.get(c.result, "na") }">{e(c.result)}</td>'
            for n in limits for c in (fv.check(n),))
        why = "; ".join(fv.failures())
        body.append(
            f'<tr class="{"bad" if not fv.passed else ""}" id="frame-{e(fv.id)}"><td>{e(fv.id)}</td>'
            f"<td>{e(fv.kind)}</td><td class=num>{e(ew)}</td><td class=num>{e(ns)}</td>"
            f"<td class=num>{e(_fmt(fv.error_urad))}</td><td class=num>{e(_fmt(fv.rotation_urad))}</td>"
            f"<td class=num>{e(_fmt(fv.time_s))}</td><td>{'step' if fv.step else 'slew'}</td>"
            f"{cells}<td>{e(fv.result)}</td><td>{e(why)}</td></tr>")
    src = "truth" if fvs.source == "truth" else "encoder"
    out.append(note + '<table id="frame-verdicts"><tr><th>frame (repeat/index)</th><th>kind</th>'
               "<th>target E/W (deg)</th><th>target N/S (deg)</th>"
               f"<th>{src} error (µrad)</th><th>rotation error (µrad)</th><th>time (s)</th>"
               f"<th>step/slew</th>{heads}<th>verdict</th><th>why</th></tr>" + "".join(body) + "</table>")
    return "\n".join(out)
