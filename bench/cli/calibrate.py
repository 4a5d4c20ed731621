"""``bench calibrate RUN [--log DB] [--out FILE.toml] [--angles encoder|commanded] [--json]``:
fit the rig's pointing model from a calibration run and write a calibration file.

RUN is a run id of the log (or ``last``). The file holds a scene-style ``[mirror]`` table
(mode general, index offsets in the commanded frame), the encoder-minus-commanded angle that
gives the encoder frame, and the fit's provenance, with the rig it was fitted on
(``rig_sha256``, ``[calibration.rig_identity]``: `bench scan` refuses it on another rig);
scan with it through ``[mirror] calibration = FILE`` in a scene or ``bench scan SCENE
--calibration FILE``. Exit 2 on bad input (unknown run, no truth-sensor data, too few
frames, a logged rig that cannot be read).
"""
from __future__ import annotations

import argparse

from bench.cli.args import run_id

import json
import math
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate", help="fit the gimbal's pointing model from a calibration run",
        description="Fit index offsets, axis tilts and mirror-normal tilt of the rig's gimbal "
                    "to a completed run's encoder angles and truth-sensor readings (e.g. of "
                    "scenes/calibration_grid.toml), report the terms that cannot be told "
                    "apart, and write a calibration file for later scans.")
    p.add_argument("run", metavar="RUN", help="run id (printed by bench scan), or 'last'")
    p.add_argument("--log", metavar="DB", default="runs/runlog.sqlite",
                   help="run log (default: runs/runlog.sqlite)")
    p.add_argument("--out", metavar="FILE", default=None,
                   help="calibration file to write (default: <log folder>/calibration-<RUN>.toml)")
    p.add_argument("--angles", choices=("encoder", "commanded"), default="encoder",
                   help="mechanical angles to fit on (default: encoder, which sees backlash)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=handle)


def _run_id(text: str, log) -> int:
    from bench.errors import InputError

    if text == "last":
        runs = log.runs()
        if not runs:
            raise InputError(f"no runs in {log.path}", "RUN")
        return int(runs[-1]["id"])
    try:
        int(text)
    except ValueError:
        raise InputError(f"must be a run id or 'last', got {text!r}", "RUN") from None
    try:
        return run_id(text)
    except argparse.ArgumentTypeError as exc:
        raise InputError(str(exc), "RUN") from None


def handle(args) -> int:
    from bench.analysis.calibrate import TERM_LABELS, TERMS, calibrate_run
    from bench.analysis.calibration_file import write_calibration
    from bench.errors import InputError
    from bench.store.runlog import RunLog

    if args.run != "last":
        _run_id(args.run, None)  # a malformed RUN is bad input whatever the log holds
    log_path = Path(args.log)
    if not log_path.is_file():
        raise InputError("no such run log", str(log_path))
    with RunLog(log_path) as log:
        run_id = _run_id(args.run, log)
        cal = calibrate_run(log, run_id, angles=args.angles)
    out = Path(args.out) if args.out else log_path.parent / f"calibration-{run_id}.toml"
    write_calibration(cal, out)
    d = cal.to_dict()
    d["file"] = str(out)
    if args.json:
        print(json.dumps(d, indent=2, sort_keys=False))
        return 0
    f = cal.fit
    print(f"calibration of run {run_id} ({d['scene']} on rig {d['rig']}, nominal "
          f"{d['nominal_mode']} mirror): {f.frames} frames on {cal.angles} angles"
          + (f", {cal.frames_left_out} settle-flagged frames left out" if cal.frames_left_out else "")
          + f", {f.iterations} Gauss-Newton steps")
    print(f"  {'term':<26} {'value µrad':>12} {'1σ µrad':>10}")
    for i, name in enumerate(TERMS):
        if i in f.kept:
            print(f"  {name:<26} {f.params[i] * 1e6:>12.3f} {f.sigma[i] * 1e6:>10.3f}   "
                  f"{TERM_LABELS[name]}")
        else:
            print(f"  {name:<26} {'not fitted':>12} {'':>10}   {TERM_LABELS[name]}")
    if f.absorbed:
        print("  not separable (held at 0; a value x of the term is absorbed as shown, times x):")
        for k, v in d["not_separable"].items():
            print(f"    {k} = {v}")
    for c in d["strong_correlations"]:
        a, b = c["terms"]
        print(f"  strongly correlated: {a} / {b} {c['correlation']:+.3f}")
    co = d["command_offsets_urad"]
    emc = d["encoder_minus_commanded_urad"]
    print(f"  index offsets for commanding: beta0 {co['beta0']:.3f} µrad, alpha0 "
          f"{co['alpha0']:.3f} µrad (encoder minus commanded: ns {emc['ns']:.3f}, ew "
          f"{emc['ew']:.3f} µrad)")
    eo = [x * 1e6 for x in cal.encoder_offsets]
    print(f"  index offsets for encoder angles: beta0 {eo[0]:.3f} µrad, alpha0 {eo[1]:.3f} µrad")
    print(f"  {'residual (model - truth sensor)':<44} {'rms µrad':>9} {'max µrad':>9}")
    rows = (("nominal model, " + cal.angles + " angles", d["residual_before_urad"]),
            ("fitted model, " + cal.angles + " angles", d["residual_after_urad"]),
            ("fitted model, commanded angles (a scan)", d["residual_commanded_urad"]))
    for label, r in rows:
        print(f"  {label:<44} {_f(r['rms']):>9} {_f(r['max']):>9}")
    rid = cal.rig_identity or {}
    print(f"  fitted on rig {rid.get('name', d['rig'])!r} (rig_sha256 {d['rig_sha256'][:12]}...: "
          f"seed {rid.get('seed')}, mounting {rid.get('mounting_deg')} deg, encoder zeros "
          f"{rid.get('encoders.ns.zero_counts')} / {rid.get('encoders.ew.zero_counts')} counts, "
          f"approach {cal.approach}); bench scan refuses it on another rig")
    print(f"wrote {out}")
    return 0


def _f(x) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.3f}"
