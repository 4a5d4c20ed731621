"""Reports of a logged run: summary.json, frames.csv, PNG plots and one index.html.

The report answers "which frames failed, and why": every frame is judged against each
per-frame criterion (``max_urad``, ``max_rotation_urad``, ``max_frame_time_s``) by
:func:`bench.analysis.verdict.judge_frames`, the one function the CSV, the page and the pytest plugin
use; RMS and the 99.73rd percentile stay run-level.

Files (format :data:`FORMAT`; summary.json has ``"format": 3`` and frames.csv starts with the
line ``# scanbench frames.csv format 3 ...``, read it with :func:`read_frames_csv`):
  summary.json  run, rig, scene, statistics, run verdict, per-frame verdict summary (failing
                count and first ids), event counts, the bus counts (``"bus"``:
                transactions, wire seconds, per link), the bus trace files, files
  frames.csv    one row per logged frame: per-criterion verdicts, then every logged value;
                every column name ends in its unit (rad, deg, urad = µrad, s, counts,
                steps, km, unitvec = a unit vector's component), angles in degrees beside
                radians; ``frame_id`` is ``repeat/index``; a sweep's window figures
                ``enc_/truth_`` ``along_urad``, ``cross_urad``, ``smear_urad`` (format 3)
Plots (matplotlib, Agg backend, imported only when a plot is asked for):
  quiver     pointing-error arrows over the field (E/W, N/S components, µrad)
  time       pointing error against scan time, with the criteria limits and resume marks
  histogram  distribution of the judged pointing error, with the limits and max / RMS / 99.73 %
  trace      targets, encoder and truth positions with the errors magnified at a stated
             scale, the region (Earth disk, sector, box) outline, in scan angles (deg)
  sweep      continuous sweeps only: per row, cross- and along-scan error at every sample
             against time from the row's start, frame windows shaded, turnarounds marked
             (:mod:`bench.report.sweeps`; summary.json's ``sweep`` and the page's Sweep section)
Only what was asked is computed: statistics the scene's criteria do not need are not
computed, a plot not asked for is not drawn, ground errors only for geostationary scenes.

Modules: :mod:`bench.report.data` (the run read back and judged), :mod:`bench.report.files`
(summary.json, frames.csv), :mod:`bench.report.plots`, :mod:`bench.report.page` (index.html).
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

from bench.errors import InputError
from bench.report.data import ReportData, collect, utc
from bench.report.files import (CSV_COLUMN_NAMES, FORMAT, read_frames_csv, summary_doc,
                                write_frames_csv, write_summary)
from bench.report.page import page_html
from bench.report.plots import PLOTS, draw_plots, parse_plots
from bench.store.runlog import RunLog

__all__ = ["CSV_COLUMN_NAMES", "FORMAT", "PLOTS", "ReportData", "collect", "parse_plots",
           "read_frames_csv", "utc", "write_report"]


def write_report(log: RunLog, run_id: int, out_dir, *, plots: Sequence[str] = PLOTS) -> dict:
    """Write the report of run ``run_id`` into ``out_dir``; returns the summary dict written."""
    data = collect(log, run_id)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the report folder: {exc.strerror}", str(out)) from None
    files = {"summary": "summary.json", "frames": "frames.csv"}
    write_frames_csv(out / "frames.csv", data)
    drawn: dict[str, str] = {}
    captions: dict[str, str] = {}
    if plots and data.frames:
        drawn, captions = draw_plots(out, data, plots)
    files.update(drawn)
    doc = summary_doc(data, files)
    write_summary(out / "summary.json", doc)
    (out / "index.html").write_text(page_html(doc, data, drawn, captions, out), encoding="utf-8")
    return doc
