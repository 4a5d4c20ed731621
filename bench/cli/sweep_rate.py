"""``bench sweep SCENE --rate 2,5,10,20``: a continuous sweep's errors against its scan rate
(see :mod:`bench.cli.sweep` for the command; this module is its ``--rate`` half).

Each rate (optical deg/s) replaces the loaded scene's ``rate`` (rad/s,
:func:`dataclasses.replace`); the frame window then follows from the rate (one frame width's
crossing time, :func:`bench.scene.sweep.integration_s`) unless the scene fixes
``frame.integration_s``, which every rate keeps. All rates are planned against the rig
(rows, soft limits, sampling) before the first run.
"""
from __future__ import annotations

import csv
import math
import sys
from dataclasses import replace
from pathlib import Path

from bench.errors import EXIT_STORAGE, InputError, StorageFault

def output_paths(scene, out_dir, kind: str = "") -> tuple[Path, Path]:
    """``<out>/sweep-<kind><stem>.csv`` and ``.png`` (kind "" for settle, "rate-" for rate;
    :mod:`bench.cli.sweep` imports it from here);
    InputError naming the scene's output.stem if either is a symlink leading outside the
    output folder (scene names must not write there)."""
    from bench.errors import InputError

    out = Path(out_dir)
    stem = f"sweep-{kind}{scene.output_stem}"
    paths = (out / f"{stem}.csv", out / f"{stem}.png")
    for p in paths:
        if p.is_symlink() and not p.resolve().is_relative_to(out.resolve()):
            raise InputError(f"{p.name} in the output folder is a symlink to {p.resolve()}, "
                             "outside the output folder; remove it", f"{scene.path}:output.stem")
    return paths


FIGURES = (("cross_scan_urad", "cross"), ("along_scan_urad", "along"), ("smear_urad", "smear"))


def parse_rate(text: str) -> list[float]:
    """'2,5,10' -> [2.0, 5.0, 10.0] (optical deg/s); InputError naming --rate otherwise."""
    from bench.cli.args import parse_list
    from bench.scene.scene_schema import RATE_MAX_DEG_S

    return parse_list(
        text, "--rate", bad_number="not a rate in optical deg/s: {part!r} (expected e.g. 2,5,10,20)",
        out_of_range=lambda v, part: None if math.isfinite(v) and 0 < v <= RATE_MAX_DEG_S else
        f"a scan rate must be above 0 and at most {RATE_MAX_DEG_S:g} optical deg/s, got {part}",
        plural="scan rates")


def varied_scenes(scene, rates, rig_cfg, calibration=None) -> list:
    """The scene at each rate, each planned against the rig as a run plans it (with the
    ``calibration`` file's gimbal when given; InputError, naming the rate, for one the rig
    cannot sweep), before any run."""
    from bench.scene import sweep as plan_sweep
    from bench.scene.planner import make_plan

    if scene.pattern != "sweep":
        raise InputError(f"--rate needs a continuous sweep; this scene's scan.pattern is "
                         f"{scene.pattern!r} (set pattern = \"sweep\", or use --settle)",
                         f"{scene.path}:scan.pattern")
    checked = scene
    if calibration is not None:
        from bench.analysis.calibration_file import apply_calibration

        checked = apply_calibration(scene, calibration)
    out = []
    for r in rates:
        varied = replace(scene, rate=math.radians(r))
        plan = make_plan(replace(checked, rate=math.radians(r)), rig_cfg)
        try:
            plan.check_limits(rig_cfg)
            plan_sweep.check_sampling(plan, plan_sweep.plan_rows(plan))
        except InputError as exc:
            raise InputError(f"--rate {r:g}: {exc.message}", exc.where) from None
        out.append(varied)
    return out


def sweep_rates(scene_path, rates, *, rig_path=None, out_dir="runs", progress=None, announce=None,
                calibration=None, force_calibration=False):
    """Run the sweep scene once per rate; returns (scene, [(rate_deg_s, RunResult)])."""
    from bench.scene.config import load_calibration, load_rig, load_scene

    scene = load_scene(scene_path)
    # a bad calibration file is bad input before any motion
    if calibration is not None:
        load_calibration(calibration)
    rig_cfg = load_rig(rig_path)
    output_paths(scene, out_dir, "rate-")  # refuse a redirected output before any motion
    scenes = varied_scenes(scene, rates, rig_cfg, calibration)
    return scene, run_variants(
        scene_path, [(r, v, f"sweep rate={r:g}deg/s") for r, v in zip(rates, scenes)], rig_cfg,
        out_dir=out_dir, progress=progress, announce=announce, calibration=calibration,
        force_calibration=force_calibration)


def run_variants(scene_path, variants, rig_cfg, *, out_dir, progress, announce, calibration,
                 force_calibration) -> list:
    """Run each ``(value, scene, label)`` of ``variants`` in turn (``bench sweep``'s
    --settle and --rate), stopping after a run that did not complete or hit a storage fault;
    returns ``[(value, RunResult)]``."""
    from bench.cli.exits import exit_code
    from bench.run.session import run_scene

    results = []
    for value, varied, label in variants:
        res = run_scene(scene_path, scene=varied, rig_cfg=rig_cfg, out_dir=out_dir,
                        progress=progress, announce=announce, label=label,
                        calibration=calibration, force_calibration=force_calibration)
        results.append((value, res))
        if res.status != "completed" or exit_code(res) == EXIT_STORAGE:
            break
    return results


def rows(results):
    """The table's rows: per rate, the run and its sweep figures (max and RMS, µrad)."""
    for rate, r in results:
        s = r.summary
        row = {"rate_deg_s": rate, "run": r.run_id, "status": r.status,
               "scan_time_s": s.get("scan_time_s"), "frames": r.frames_logged}
        for section, short in FIGURES:
            st = s.get(section) or {}
            row[f"{short}_max_urad"] = st.get("max")
            row[f"{short}_rms_urad"] = st.get("rms")
        row["passed"] = r.passed
        yield row


def fmt(v, spec=".2f") -> str:
    """A table cell: ``v`` by ``spec``, or n/a."""
    return "n/a" if v is None else format(v, spec)


def write_outputs(scene, results, out_dir):
    """The table as CSV and the plot as PNG (``sweep-rate-<stem>``); returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    table = list(rows(results))
    csv_path, png = output_paths(scene, out_dir, "rate-")
    with open(csv_path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    drawn = [r for r in table if r["scan_time_s"] is not None]
    for (_section, short), color in zip(FIGURES, ("tab:blue", "tab:orange", "tab:green")):
        for stat, style in (("max", "o-"), ("rms", "s--")):
            pts = [(r["scan_time_s"], r[f"{short}_{stat}_urad"]) for r in drawn
                   if r[f"{short}_{stat}_urad"] is not None]
            if pts:
                ax.plot(*zip(*sorted(pts)), style, color=color, ms=4,
                        label=f"{short}-scan {stat}" if short != "smear" else f"smear {stat}",
                        gid=f"{short}:{stat}")
    for r in drawn:
        if r["cross_max_urad"] is not None:
            ax.annotate(f"{r['rate_deg_s']:g}°/s", (r["scan_time_s"], r["cross_max_urad"]),
                        textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("scan duration (s)")
    ax.set_ylabel("error over the frame windows (µrad)")
    ax.set_title(f"{scene.name}: sweep errors against scan duration (labels: scan rate)")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return csv_path, png


def handle_rate(args) -> int:
    from bench.cli.exits import exit_code

    rates = parse_rate(args.rate)
    scene, results = sweep_rates(args.scene, rates, rig_path=args.rig, out_dir=args.out,
                                 progress=sys.stderr, announce=lambda s: print(s, flush=True),
                                 calibration=args.calibration,
                                 force_calibration=args.force_calibration)
    print(f"{'deg/s':>6} {'run':>4} {'scan s':>8} {'cross max':>9} {'cross rms':>9} "
          f"{'along max':>9} {'along rms':>9} {'smear max':>9} {'smear rms':>9}  status  (µrad)")
    for r in rows(results):
        print(f"{r['rate_deg_s']:>6g} {r['run']:>4} {fmt(r['scan_time_s'], '.3f'):>8} "
              + " ".join(f"{fmt(r[f'{s}_{k}_urad']):>9}" for _x, s in FIGURES for k in ("max", "rms"))
              + f"  {r['status']}{'' if r['passed'] else ' (criteria fail)'}")
    try:
        csv_path, png = write_outputs(scene, results, args.out)
    except OSError as exc:  # a full disk or read-only folder: the runs are logged, the table not
        raise StorageFault(args.out, exc.strerror or str(exc),
                           "writing the rate sweep's table and plot") from None
    print(f"table {csv_path}, plot {png}")
    last = results[-1][1]
    if exit_code(last) == EXIT_STORAGE or last.status != "completed":
        return exit_code(last)
    return 0
