"""The report's data files: summary.json and frames.csv (format :data:`FORMAT`), and the
reader acceptance scripts use for frames.csv (:func:`read_frames_csv`)."""
from __future__ import annotations

import csv
import json
import math
import re
from collections import Counter
from pathlib import Path

import numpy as np

from bench.analysis.verdict import FRAME_CRITERIA
from bench.errors import InputError
from bench.report.data import DEG as _DEG, ReportData, calibration_of_run, utc
from bench.report.sweeps import sweep_info

FORMAT = 3  # of summary.json and frames.csv (1: the run log's column names, no units; 2: no
            # sweep window columns)
CSV_HEADER = (f"# scanbench frames.csv format {FORMAT}: one row per logged frame; units in the "
              "column names (rad, deg, urad = microradian, s, counts, steps, km, unitvec = unit-"
              "vector component); check_* columns: pass, fail, n/a (criterion does not apply), "
              "empty (criterion not set)")


# -- summary.json -----------------------------------------------------------------------------

def summary_doc(data: ReportData, files: dict) -> dict:
    """The summary.json document of a report whose files are ``files`` (name -> file name)."""
    run, scene = data.run, data.scene
    cal = calibration_of_run(run, scene)
    return {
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
        # the links' bus work, the parts of a resumed run added (None: a log from before
        # schema 2, or a run that ended before its counts were logged)
        "bus": data.bus,
        "traces": data.traces,
        # a continuous sweep's settings (None: the run swept nothing); its window figures'
        # statistics are the summary's cross_scan_urad, along_scan_urad and smear_urad
        "sweep": sweep_info(data),
        "files": files,
    }


def write_summary(path: Path, doc: dict) -> None:
    path.write_text(json.dumps(doc, indent=2, default=_json_default) + "\n", encoding="utf-8")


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
    # continuous sweeps: each frame window's figures (bench.analysis.sweep), empty otherwise
    *((f"{w}_{n}_urad", _v(f"{w}_{n}_urad")) for w in ("enc", "truth")
      for n in ("along", "cross", "smear")),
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

