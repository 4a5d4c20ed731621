"""``bench model forward|inverse|range|table``: the optics model from the command line.

Angles are taken and printed in degrees. Bad input (unknown mirror, not a number, NaN or
inf, unreachable target, |ew| or |ns| of 90° or more, grazing incidence) is one line on stderr
and exit code 2; no command prints a result for a direction other than the one asked for.
"""
from __future__ import annotations

import json
import math
import sys

_MIRRORS = "{planar,y45,x45}"


def register(subparsers) -> None:
    p = subparsers.add_parser("model", help="the optics model: forward, inverse, range, table",
                              description="The two-axis scan-mirror optics model (docs/architecture.md §3). "
                                          "Angles in degrees.")
    sub = p.add_subparsers(dest="model_command", metavar="SUBCOMMAND", parser_class=type(p))
    sub.required = True

    f = sub.add_parser("forward", help="mechanical angles -> line of sight, optical angles, trace, rotation")
    f.add_argument("--mirror", required=True, metavar=_MIRRORS, help="mirror mode")
    f.add_argument("--beta", required=True, metavar="DEG", help="mechanical N/S angle β (degrees)")
    f.add_argument("--alpha", required=True, metavar="DEG", help="mechanical E/W angle α (degrees)")
    f.add_argument("--json", action="store_true", help="print JSON")
    f.set_defaults(func=run_forward)

    i = sub.add_parser("inverse", help="optical angles -> mechanical angles (branch nearest zero)")
    i.add_argument("--mirror", required=True, metavar=_MIRRORS, help="mirror mode")
    i.add_argument("--ew", required=True, metavar="DEG", help="optical E/W angle (degrees, +east)")
    i.add_argument("--ns", required=True, metavar="DEG", help="optical N/S angle (degrees, +north)")
    i.add_argument("--json", action="store_true", help="print JSON")
    i.set_defaults(func=run_inverse)

    r = sub.add_parser("range", help="largest |β|, |α|, |δ| needed over a field of view")
    r.add_argument("--mirror", required=True, metavar=_MIRRORS, help="mirror mode")
    r.add_argument("--fov-ew", required=True, metavar="DEG", help="full E/W field width (degrees)")
    r.add_argument("--fov-ns", required=True, metavar="DEG", help="full N/S field height (degrees)")
    r.add_argument("--json", action="store_true", help="print JSON")
    r.set_defaults(func=run_range)

    t = sub.add_parser("table", help="the paper's Table 1: as printed, reconstructed, recomputed")
    t.set_defaults(func=run_table)


def _deg(text: str, option: str) -> float:
    """A finite number of degrees from the command line, in radians; else InputError."""
    from bench.errors import InputError

    try:
        v = float(text)
    except ValueError:
        raise InputError(f"not a number: {text!r}", where=option) from None
    if not math.isfinite(v):
        raise InputError(f"must be a finite number of degrees, got {text!r}", where=option)
    return math.radians(v)


def _pose_dict(mirror, beta: float, alpha: float) -> dict:
    """Forward result at (beta, alpha) radians as the JSON dict; grazing raises InputError."""
    from bench.errors import InputError

    fwd = mirror.forward(beta, alpha)
    los = [float(x) for x in fwd.los]
    if bool(fwd.grazing):
        raise InputError(
            f"grazing incidence: β={math.degrees(beta):.6g}°, α={math.degrees(alpha):.6g}° give a line of "
            f"sight {tuple(round(x, 9) for x in los)} that does not reach the target plane y = -1",
            where=f"model forward --mirror {mirror.name}")
    d = math.degrees
    return {
        "mirror": mirror.name,
        "beta_deg": d(beta), "alpha_deg": d(alpha),
        "ew_deg": d(float(fwd.ew)), "ns_deg": d(float(fwd.ns)), "rotation_deg": d(float(fwd.rotation)),
        "trace_x": float(fwd.trace_x), "trace_z": float(fwd.trace_z),
        "los": los,
    }


_ROWS = [
    ("beta", "beta_deg", "deg", "mechanical N/S, about the outer axis"),
    ("alpha", "alpha_deg", "deg", "mechanical E/W, about the inner axis"),
    ("ew", "ew_deg", "deg", "optical E/W (+east)"),
    ("ns", "ns_deg", "deg", "optical N/S (+north)"),
    ("rotation", "rotation_deg", "deg", "image rotation δ"),
    ("trace_x", "trace_x", "", "on the target plane y = -1"),
    ("trace_z", "trace_z", "", "on the target plane y = -1"),
]


def _print_pose(d: dict) -> None:
    out = [f"{'mirror':<10}{d['mirror']}"]
    for label, key, unit, what in _ROWS:
        out.append(f"{label:<10}{d[key]:>16.9f} {unit:<4} {what}")
    los = ", ".join(f"{x:.12f}" for x in d["los"])
    out.append(f"{'los':<10}({los})  unit vector, mirror frame")
    sys.stdout.write("\n".join(out) + "\n")


def _emit(d: dict, as_json: bool, printer) -> int:
    if as_json:
        sys.stdout.write(json.dumps(d, indent=1) + "\n")
    else:
        printer(d)
    return 0


def run_forward(args) -> int:
    from bench.model import Mirror

    mirror = Mirror.named(args.mirror)
    d = _pose_dict(mirror, _deg(args.beta, "--beta"), _deg(args.alpha, "--alpha"))
    return _emit(d, args.json, _print_pose)


def run_inverse(args) -> int:
    from bench.model import Mirror

    from bench.errors import UnreachableError
    from bench.model import los_from_scan_angles, pointing_error

    mirror = Mirror.named(args.mirror)
    ew, ns = _deg(args.ew, "--ew"), _deg(args.ns, "--ns")
    beta, alpha = mirror.inverse(ew, ns)  # UnreachableError (exit 2), e.g. |ew| or |ns| >= 90°
    d = _pose_dict(mirror, beta, alpha)
    # never print a pose for another direction than the one asked for
    err = float(pointing_error(d["los"], los_from_scan_angles(ew, ns)).total)
    if not err <= 1e-9:
        raise UnreachableError(f"the pose found points {err:.3g} rad away from ew={args.ew}°, ns={args.ns}°",
                               where=f"model inverse --mirror {mirror.name}")
    return _emit(d, args.json, _print_pose)


def _print_range(d: dict) -> None:
    out = [f"{'mirror':<10}{d['mirror']}",
           f"{'field':<10}{d['fov_ew_deg']:g}° (E/W) x {d['fov_ns_deg']:g}° (N/S), centred on 0",
           f"{'':<10}{'max (deg)':>14}   where: ew, ns (deg)"]
    for label, key in (("|beta|", "beta"), ("|alpha|", "alpha"), ("|rotation|", "rotation")):
        e, n = d[f"{key}_at_deg"]
        out.append(f"{label:<10}{d[f'{key}_max_deg']:>14.9f}   {e:+.6f}, {n:+.6f}")
    sys.stdout.write("\n".join(out) + "\n")


def run_range(args) -> int:
    from bench.errors import InputError
    from bench.model import Mirror, fov_range

    mirror = Mirror.named(args.mirror)
    fe, fn = _deg(args.fov_ew, "--fov-ew"), _deg(args.fov_ns, "--fov-ns")
    for v, opt in ((fe, "--fov-ew"), (fn, "--fov-ns")):
        if v < 0:
            raise InputError(f"must be >= 0 degrees, got {math.degrees(v):g}", where=opt)
    r = fov_range(mirror, fe, fn)
    d = math.degrees
    out = {"mirror": mirror.name, "fov_ew_deg": d(fe), "fov_ns_deg": d(fn),
           "beta_max_deg": d(r.beta_max), "alpha_max_deg": d(r.alpha_max),
           "rotation_max_deg": d(r.rotation_max),
           "beta_at_deg": [d(x) for x in r.beta_at], "alpha_at_deg": [d(x) for x in r.alpha_at],
           "rotation_at_deg": [d(x) for x in r.rotation_at]}
    return _emit(out, args.json, _print_range)


def run_table(args) -> int:
    from bench.model.paper import table_report  # lazy: only `table` needs the paper module

    sys.stdout.write(table_report())
    return 0
