"""``bench plan SCENE [--rig FILE] [--json] [--draw PNG]``: print (and draw) a scene's plan."""
from __future__ import annotations

import json
import math
import sys


def register(subparsers) -> None:
    p = subparsers.add_parser("plan", help="plan a scene: frames, frames left out, duration",
                              description="Plan a scene on a rig (the simulated rig by default) "
                                          "and print the frames (degrees), the frames left out "
                                          "and why, the coverage check and the estimated duration.")
    p.add_argument("scene", metavar="SCENE", help="scene TOML file")
    p.add_argument("--rig", metavar="FILE", default=None,
                   help="rig TOML file (default: the simulated rig)")
    p.add_argument("--json", action="store_true", help="print the plan as JSON")
    p.add_argument("--draw", metavar="PNG", default=None,
                   help="draw the footprints, the region and the visit order into PNG")
    p.set_defaults(func=run)


def run(args) -> int:
    from bench.scene.config import load_rig, load_scene
    from bench.errors import InputError
    from bench.scene.planner import make_plan

    scene = load_scene(args.scene)
    rig = load_rig(args.rig)
    plan = make_plan(scene, rig)
    plan.check_limits(rig)  # raises InputError (exit 2) naming the first offending frame
    if args.draw:
        if not args.draw.lower().endswith(".png"):
            raise InputError("must be a .png file name", f"--draw {args.draw}")
        try:
            draw(plan, args.draw)
        except OSError as exc:  # no such folder, no permission
            raise InputError(f"cannot write: {exc.strerror}", f"--draw {args.draw}") from None
    if args.json:
        json.dump(plan.to_dict(), sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        sys.stdout.write(format_plan(plan, rig))
    return 0


def format_plan(plan, rig) -> str:
    """The plan as text: a summary, then one line per frame (degrees, steps)."""
    d = math.degrees
    sc = plan.scene
    n_img = sum(f.kind == "image" for f in plan.frames)
    n_space = len(plan.frames) - n_img
    why = ", ".join(f"{k}: {v}" for k, v in sorted(plan.left_out_why.items())) or "none"
    lines = [
        f"scene {sc.name} ({sc.path}): region {sc.region.kind}, {sc.mirror_mode} mirror, "
        f"{sc.pattern}, {sc.repeats} repeat{'s' if sc.repeats != 1 else ''}",
        f"rig {rig.name} ({rig.path})",
        f"frames: {len(plan.frames)} ({n_img} image, {n_space} space look"
        f"{'s' if n_space != 1 else ''}) "
        f"from {plan.candidates} candidate position{'s' if plan.candidates != 1 else ''}",
        f"left out: {plan.left_out} ({why})",
    ]
    c = plan.coverage
    if c is not None and sc.region.kind in ("point", "grid"):
        lines.append(f"coverage: {'complete' if c.complete else 'INCOMPLETE'} "
                     f"(every target inside its frame's footprint)")
    elif c is not None:
        lines.append(f"coverage: {'complete' if c.complete else 'INCOMPLETE'}, uncovered "
                     f"{c.uncovered_area / (math.pi / 180) ** 2:.3g} deg^2 of "
                     f"{c.region_area / (math.pi / 180) ** 2:.3f} deg^2, grid step "
                     f"{d(c.step_ew):.4f} x {d(c.step_ns):.4f} deg (ew x ns) after "
                     f"{c.iterations} iteration{'s' if c.iterations != 1 else ''}")
    spread = (f" +- {plan.settle_sd_s:.2f} s (1 sd over encoder noise)"
              if plan.settle_sd_s > 0 else "")
    total = plan.estimated_duration_s
    lines.append(f"estimated duration: {total:.2f} s (slews "
                 f"{plan.slew_s:.2f} s, settle {plan.settle_s:.2f} s{spread}, bus "
                 f"{plan.bus_s:.2f} s, overhead {plan.overhead_s:.2f} s)")
    # every transaction: the frames' (bus_s) and the settle samples' before each reading,
    # which the settle time holds (settle_bus_s: counted there, not again in bus_s)
    in_settle = plan.estimate.settle_bus_s
    bus = plan.bus_s + in_settle
    lines.append(f"bus time: {bus:.2f} s, {100 * bus / total if total else 0:.1f} % of "
                 f"the scan (the wire time of each transaction at the rig's rates, and each link's "
                 f"latency_s" + (f"; {in_settle:.2f} s of it the settle samples' reads, inside the "
                                 f"settle time" if in_settle > 0 else "") + ")")
    if plan.settle_timeouts >= 0.5:
        lines.append(f"settle: the encoder rule is expected to time out on about "
                     f"{plan.settle_timeouts:.0f} frame{'s' if round(plan.settle_timeouts) != 1 else ''}"
                     f" ({sc.path}:settle.timeout_s)")
    if plan.estimate_note:
        lines.append(f"note: {plan.estimate_note}")
    if sc.pattern == "sweep":
        lines += sweep_lines(plan)
    lines.append("soft limits: ok")
    lines.append(f"{'#':>5} {'rep':>3} {'kind':<5} {'row':>3} {'ew_deg':>9} {'ns_deg':>9} "
                 f"{'beta_deg':>9} {'alpha_deg':>9} {'steps_ns':>9} {'steps_ew':>9} {'rot_deg':>8}")
    for f in plan.frames:
        lines.append(f"{f.index:>5} {f.repeat:>3} {f.kind:<5} {f.row:>3} {d(f.ew):>9.4f} "
                     f"{d(f.ns):>9.4f} {d(f.beta):>9.4f} {d(f.alpha):>9.4f} {f.steps_ns:>9} "
                     f"{f.steps_ew:>9} {d(f.rotation) + 0.0:>8.4f}")
    return "\n".join(lines) + "\n"


def sweep_lines(plan) -> list[str]:
    """A sweep plan's rows: rate, sampling, windows, and whether the N/S axis is streamed."""
    from bench.scene import sweep

    rows = plan.rows
    if not rows:
        return ["sweep: no rows (no image frames)"]
    rate = math.degrees(rows[0].rate)
    win = sweep.integration_s(plan, rows[0].rate)
    spd = [r.speed for r in rows]
    streamed = sum(r.streams_ns for r in rows)
    src = "scan.rate_deg_s" if getattr(plan.scene, "rate", None) is not None else \
        f"default: {sweep.RATE_DEFAULT_SHARE:g} x the E/W axis's max speed"
    out = [f"sweep: {len(rows)} rows at {rate:.3f} deg/s optical ({src}); E/W "
           f"{min(spd):.0f}-{max(spd):.0f} steps/s, run-up {max(r.runup for r in rows):.0f} steps; "
           f"samples at {plan.scene.sample_hz:g} Hz; frame window {win * 1e3:.1f} ms",
           f"sweep: N/S streamed along {streamed} of {len(rows)} rows to hold each line "
           f"({plan.scene.mirror_mode} mirror)" if streamed else
           ("sweep: warning: " + held) if (held := sweep.held_note(plan, rows)) else
           "sweep: the N/S axis stands during each row (the line is straight in x45 mode)"]
    for r in rows:
        out.append(f"  row {r.row:>3} rep {r.repeat}: {'east' if r.direction > 0 else 'west'}, "
                   f"ns {math.degrees(r.ns):.4f} deg, ew {math.degrees(r.ew0):.4f} -> "
                   f"{math.degrees(r.ew1):.4f} deg, {len(r.frames)} frames, {r.duration:.3f} s "
                   f"(+ {r.lead_s:.3f} s run-up and run-down)"
                   + ("" if r.held_drift is None else
                      f", N/S held: the curve departs up to {r.held_drift * 1e6:.0f} µrad"))
    return out


def draw(plan, png_path: str) -> None:
    """Footprints over the field, the region (Earth disk outline when geostationary), order."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from bench.scene import coverage as cov
    from bench.scene.config import FIELD_EW_DEG, FIELD_NS_DEG

    d = np.degrees
    sc = plan.scene
    fig, ax = plt.subplots(figsize=(7.5, 7))
    hw, hn = FIELD_EW_DEG / 2, FIELD_NS_DEG / 2
    ax.plot([-hw, hw, hw, -hw, -hw], [-hn, -hn, hn, hn, -hn], color="0.5", lw=1, ls=":",
            label=f"field {FIELD_EW_DEG:g} x {FIELD_NS_DEG:g} deg")
    if sc.geostationary:
        x, y = cov.earth_disk(mounting=getattr(plan, "mounting", None)).exterior.xy
        ax.plot(d(x), d(y), color="tab:blue", lw=1.5, label="Earth disk")
    reg = plan.region
    if sc.region.kind in ("box", "sector"):
        x, y = reg.exterior.xy
        ax.plot(d(x), d(y), color="tab:green", lw=1.5, label=f"region ({sc.region.kind})")
    elif sc.region.kind in ("point", "grid"):
        pts = np.array([reg.coords[0]]) if sc.region.kind == "point" else \
            np.array([[p.x, p.y] for p in reg.geoms])
        ax.plot(d(pts[:, 0]), d(pts[:, 1]), "x", color="tab:green", ms=5, label="targets")
    seen = set()
    for f, poly in zip(plan.frames, plan.footprints):
        key = (round(f.ew, 12), round(f.ns, 12))
        if key in seen:
            continue
        seen.add(key)
        x, y = poly.exterior.xy
        colour = "tab:purple" if f.kind == "space" else "tab:orange"
        ax.fill(d(x), d(y), facecolor=colour, alpha=0.12, edgecolor=colour, lw=0.6)
    ew = d([f.ew for f in plan.frames])
    ns = d([f.ns for f in plan.frames])
    ax.plot(ew, ns, "-", color="k", lw=0.7, alpha=0.7, label="visit order")
    for i, r in enumerate(plan.rows):   # a sweep's swaths: the row, then run-up and run-down
        ext = np.degrees([r.ew0, r.ew1])
        ax.plot(ext, d([r.ns, r.ns]), "-", color="tab:red", lw=2.0, alpha=0.6,
                label="swath (constant-rate line)" if i == 0 else None)
        a = np.sort([r.start[1], r.end_ew])
        sel = (r.path_alpha >= a[0]) & (r.path_alpha <= a[1])
        ax.plot(d(r.path_ew[sel]), d(np.full(int(sel.sum()), r.ns)), ":", color="tab:red",
                lw=1.0, label="run-up and run-down" if i == 0 else None)
    if len(ew):
        ax.plot(ew[:1], ns[:1], "o", color="tab:green", label="first frame")
        ax.plot(ew[-1:], ns[-1:], "s", color="tab:red", label="last frame")
    ax.set_xlabel("E/W optical angle ew (deg, east +)")
    ax.set_ylabel("N/S optical angle ns (deg, north +)")
    ax.set_title(f"{sc.name}: {len(plan.frames)} frames, {plan.left_out} left out, "
                 f"~{plan.estimated_duration_s:.1f} s")
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    try:
        fig.savefig(png_path, dpi=110)
    finally:
        plt.close(fig)
