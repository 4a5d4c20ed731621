"""``bench sweep SCENE --settle 0,0.05,0.1,0.2 | --rate 2,5,10,20 [--rig FILE] [--out DIR]``:
error against run time.

``--settle``: runs the scene once per settle time (a fixed dwell of that many seconds after
each move, replacing the scene's settle rule), then prints a table of pointing error (max,
RMS, 99.73 %) against scan duration and draws it to ``<out>/sweep-<stem>.png`` (with the
numbers in ``<out>/sweep-<stem>.csv``).

``--rate`` (continuous sweeps, ``scan.pattern = "sweep"``; a step-stare scene is refused):
runs the scene once per scan rate (optical deg/s, replacing ``scan.rate_deg_s``), then prints
cross-scan error, along-scan error and smear (max and RMS over the frame windows) against scan
duration, and writes ``<out>/sweep-rate-<stem>.csv`` and ``.png``. The frame window follows
the rate (one frame width's crossing time) unless the scene fixes ``frame.integration_s``:
then every rate integrates that long, as the one detector would. Every rate is planned
against the rig before the first run, so a rate the axis cannot do is the plan's InputError
(exit 2) before anything moves. ``--rate`` and ``--settle`` are mutually exclusive.

Every run is logged in ``<out>/runlog.sqlite`` as usual. Exit codes: 0 every run completed,
2 bad input, 3 device fault, 130 stopped.
"""
from __future__ import annotations

import csv
import math
import sys
from dataclasses import replace
from pathlib import Path

from bench.cli.args import parse_list
from bench.cli.sweep_rate import fmt, output_paths, run_variants
from bench.errors import EXIT_STORAGE, StorageFault


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep", help="run a scene at several settle times or scan rates: error against scan duration")
    p.add_argument("scene", metavar="SCENE", help="scene TOML file")
    p.add_argument("--settle", metavar="LIST", default=None,
                   help="comma-separated settle (dwell) times in seconds, e.g. 0,0.05,0.1,0.2")
    p.add_argument("--rate", metavar="LIST", default=None,
                   help="comma-separated scan rates of a sweep scene, optical deg/s, e.g. "
                        "2,5,10,20 (not with --settle)")
    p.add_argument("--rig", metavar="FILE", default=None,
                   help="rig TOML file (default: the built-in simulated rig)")
    p.add_argument("--out", metavar="DIR", default="runs",
                   help="output folder (default: ./runs)")
    p.add_argument("--calibration", metavar="FILE", default=None,
                   help="sweep with the gimbal of this `bench calibrate` file (without it the "
                        "rig's misalignments can hide what settling changes)")
    p.add_argument("--force-calibration", action="store_true",
                   help="sweep with a calibration fitted on another rig (or recording none) "
                        "instead of refusing it; each run's log records the override")
    p.set_defaults(func=handle)


def parse_settle(text: str) -> list[float]:
    """'0,0.05,0.1' -> [0.0, 0.05, 0.1] (seconds); InputError naming --settle otherwise."""
    return parse_list(
        text, "--settle", bad_number="not a number of seconds: {part!r} (expected e.g. 0,0.05,0.1)",
        out_of_range=lambda v, part: None if math.isfinite(v) and 0 <= v <= 60 else
        f"settle time must be between 0 and 60 s, got {part}", plural="settle times")


def sweep(scene_path, settles, *, rig_path=None, out_dir="runs", progress=None, announce=None,
          calibration=None, force_calibration=False):
    """Run the scene once per settle time (with the gimbal of the ``calibration`` file if
    given); returns (scene, [(settle_s, RunResult)]) in order."""
    from bench.scene.config import Settle, load_rig, load_scene

    scene = load_scene(scene_path)
    if calibration is not None:  # a bad file is bad input before any motion
        from bench.scene.config import load_calibration

        load_calibration(calibration)
    rig_cfg = load_rig(rig_path)
    output_paths(scene, out_dir)  # refuse a redirected output before any motion
    return scene, run_variants(
        scene_path, [(s, replace(scene, settle=Settle("dwell", dwell_s=float(s))),
                      f"sweep settle={s:g}s") for s in settles], rig_cfg,
        out_dir=out_dir, progress=progress, announce=announce, calibration=calibration,
        force_calibration=force_calibration)


def _rows(results):
    for s, r in results:
        p = r.summary.get("pointing_urad") or {}
        yield {"settle_s": s, "run": r.run_id, "status": r.status,
               "scan_time_s": r.summary.get("scan_time_s"), "frames": r.frames_logged,
               "max_urad": p.get("max"), "rms_urad": p.get("rms"), "p9973_urad": p.get("p9973"),
               "passed": r.passed}


def write_outputs(scene, results, out_dir) -> tuple[Path, Path]:
    """Table as CSV and the plot as PNG in ``out_dir``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(_rows(results))
    csv_path, png = output_paths(scene, out_dir)
    with open(csv_path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    # a run stopped before its first frame has no point to draw (its CSV row says so)
    drawn = [r for r in rows if r["scan_time_s"] is not None and r["max_urad"] is not None]
    for key, mark in (("max_urad", "o-"), ("p9973_urad", "s-"), ("rms_urad", "^-")):
        pts = [(r["scan_time_s"], r[key]) for r in drawn if r[key] is not None]
        if pts:
            ax.plot(*zip(*pts), mark, label=key.replace("_urad", ""))
    for r in drawn:
        ax.annotate(f"{r['settle_s']:g} s", (r["scan_time_s"], r["max_urad"]),
                    textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("scan duration (s)")
    ax.set_ylabel("pointing error (µrad)")
    ax.set_title(f"{scene.name}: pointing error against scan duration (labels: settle time)")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return csv_path, png


def handle(args) -> int:
    from bench.cli.exits import exit_code
    from bench.errors import InputError

    if args.rate is not None and args.settle is not None:
        raise InputError("--rate and --settle are mutually exclusive: give one", "--rate")
    if args.rate is not None:
        from bench.cli.sweep_rate import handle_rate

        return handle_rate(args)
    if args.settle is None:
        raise InputError("give --settle LIST (seconds) or --rate LIST (optical deg/s)", "bench sweep")
    settles = parse_settle(args.settle)
    scene, results = sweep(args.scene, settles, rig_path=args.rig, out_dir=args.out,
                           progress=sys.stderr, announce=lambda s: print(s, flush=True),
                           calibration=args.calibration,
                           force_calibration=args.force_calibration)
    print(f"{'settle s':>9} {'run':>5} {'scan s':>9} {'max µrad':>9} {'rms µrad':>9} "
          f"{'p99.73':>9}  status")
    for r in _rows(results):
        print(f"{r['settle_s']:>9g} {r['run']:>5} {fmt(r['scan_time_s'], '.3f'):>9} "
              f"{fmt(r['max_urad']):>9} {fmt(r['rms_urad']):>9} {fmt(r['p9973_urad']):>9}  "
              f"{r['status']}{'' if r['passed'] else ' (criteria fail)'}")
    try:
        csv_path, png = write_outputs(scene, results, args.out)
    except OSError as exc:  # a full disk or read-only folder: the runs are logged, the table not
        raise StorageFault(args.out, exc.strerror or str(exc),
                           "writing the sweep's table and plot") from None
    print(f"table {csv_path}, plot {png}")
    last = results[-1][1]
    if exit_code(last) == EXIT_STORAGE or last.status != "completed":
        return exit_code(last)
    return 0
