"""The report's plots (matplotlib, Agg backend, imported only when a plot is asked for): one
figure function per plot, each returning (figure, caption); :func:`draw_plots` saves the ones
asked for as PNG files."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from bench.analysis.verdict import FAIL, NA, PASS
from bench.errors import InputError
from bench.report.data import DEG as _DEG, ReportData
from bench.report.sweeps import figure_sweep

PLOTS = ("quiver", "time", "histogram", "trace", "sweep")  # sweep: continuous sweeps only
OFF_SCALE = 4.0  # a limit more than this many times the largest error is noted, not drawn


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
           "histogram": (figure_histogram, "histogram.png"), "trace": (figure_trace, "trace.png"),
           "sweep": (figure_sweep, "sweep_rows.png")}


def draw_plots(out: Path, data: ReportData, plots) -> tuple[dict, dict]:
    """Draw the plots asked for into ``out``: ({name: file name}, {name: caption}), in the
    order of :data:`PLOTS`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    drawn, captions = {}, {}
    try:
        for name in PLOTS:  # in a fixed order, whatever order they were asked in
            if name not in plots:
                continue
            build, fname = FIGURES[name]
            built = build(plt, data)
            if built is None:   # nothing to draw (the sweep plot of a run that swept nothing)
                continue
            fig, captions[name] = built
            drawn[name] = _save(fig, out / fname)
            plt.close(fig)
    finally:
        plt.close("all")
    return drawn, captions


def _save(fig, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110, bbox_inches="tight")  # legends outside the axes stay in
    return path.name

