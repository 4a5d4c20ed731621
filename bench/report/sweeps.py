"""The sweep part of a report (continuous E/W sweeps, ``[scan] pattern = "sweep"``): the
per-sample tracks of each swept row recomputed from the streams in the run log
(:meth:`bench.store.runlog.RunLog.sweep_rows`) by :mod:`bench.analysis.sweep`, the code the
engine judged them with, and the ``sweep`` plot: per row, cross-scan and along-scan error
against time from the row's start, frame windows shaded, turnarounds marked, limits drawn.

A row's track needs the rig's encoder scales (the logged rig text) and the scene's mirror
(the logged scene text); when either no longer loads, the row has no encoder track and the
plot says so. Frames belong to the row of their repeat whose line they lie on (the frame's
target N/S angle is the row's ``ns``). A row's frames are logged once its pass is done (a row
stopped mid-sweep logs none and is re-swept on resume), so they share the clock of the pass
the log keeps last; a window outside that pass's streams is not drawn.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from bench.analysis import sweep as sw
from bench.report.data import DEG as _DEG, ReportData

OFF_SCALE = 4.0   # as bench.report.plots: a limit beyond this x the data is noted, not drawn
_LIMITS = (("cross", "max_cross_scan_urad", "cross-scan"),
           ("along", "max_along_scan_urad", "along-scan"))


@dataclass(frozen=True)
class LoggedRow:
    """A swept row as the log keeps it: what :mod:`bench.analysis.sweep` needs of a
    :class:`bench.scene.sweep.Row` (its ideal line)."""

    repeat: int
    row: int
    t_row0: float
    rate: float
    direction: int
    ew0: float
    ns: float

    def ideal_ew(self, t):
        return self.ew0 + self.direction * self.rate * np.asarray(t, dtype=float)


@dataclass
class RowTracks:
    """One row of a report: its logged row, its tracks (None when not recomputable), its
    frames' windows and when the row ends (s from ``t_row0``)."""

    row: LoggedRow
    enc: sw.Track | None
    truth: sw.Track | None
    windows: list = field(default_factory=list)   # (t_open, t_close), s from t_row0
    end_s: float | None = None
    span: tuple[float, float] = (0.0, 0.0)        # the streams' time span, s from t_row0


class _Scales:
    """The rig's encoder scales as :func:`bench.analysis.sweep.encoder_track` takes them."""

    def __init__(self, rig):
        self.counts = [(rig.encoders[r].zero_counts, rig.encoders[r].counts_per_rad)
                       for r in ("ns", "ew")]


def row_tracks(data: ReportData) -> list[RowTracks]:
    """Each swept row (last pass) with its tracks recomputed from the logged streams."""
    scene, rig = data.scene, data.rig
    scales = _Scales(rig) if rig is not None else None
    mirror = getattr(scene, "mirror", None)
    cal = getattr(scene, "calibration", None)
    emc = getattr(cal, "encoder_minus_commanded", None) or (0.0, 0.0)
    out = []
    for d in data.sweep:
        row = LoggedRow(int(d["repeat"]), int(d["row"]), float(d["t_row0"]), float(d["rate"]),
                        int(d["direction"]), float(d["ew0"]), float(d["ns"]))
        enc = None
        if d["enc"] is not None and scales is not None and mirror is not None:
            t, c_ns, c_ew, t_ns = d["enc"]
            enc = sw.encoder_track(row, row.t_row0, mirror, t, c_ns, c_ew, scales, emc, t_ns)
        truth = sw.truth_track(row, row.t_row0, *d["truth"]) if d.get("truth") is not None else None
        ts = [tr.t for tr in (enc, truth) if tr is not None and tr.t.size]
        if not ts and d["enc"] is not None and d["enc"][0].size:
            ts = [d["enc"][0]]
        span = ((min(float(t[0]) for t in ts) - row.t_row0, max(float(t[-1]) for t in ts) - row.t_row0)
                if ts else (0.0, 0.0))
        rt = RowTracks(row, enc, truth, span=span)
        mine = [f for f in data.frames if f.get("repeat") == row.repeat
                and f.get("target_ns") is not None and abs(f["target_ns"] - row.ns) < 1e-9
                and f.get("t_moved") is not None and f.get("settle_s") is not None]
        for f in mine:
            o = float(f["t_moved"]) - row.t_row0
            if span[0] <= o <= span[1]:
                rt.windows.append((o, o + float(f["settle_s"])))
        if mine and scene is not None:
            last = max(mine, key=lambda f: row.direction * f["target_ew"])
            ew1 = last["target_ew"] + row.direction * scene.frame_ew / 2.0
            rt.end_s = abs(ew1 - row.ew0) / row.rate
        elif rt.windows:
            rt.end_s = max(c for _, c in rt.windows)
        out.append(rt)
    return out


def sweep_info(data: ReportData) -> dict | None:
    """The sweep's settings for the page: rate (optical deg/s), sample rate (Hz), window (s,
    and whether the scene fixes it); None for a run that swept nothing."""
    if not data.sweep:
        return None
    scene = data.scene
    rate = float(data.sweep[0]["rate"])
    fixed = getattr(scene, "integration_s", None)
    window = fixed if fixed is not None else (scene.frame_ew / rate if scene is not None else None)
    return {"rate_deg_s": rate * _DEG, "sample_hz": getattr(scene, "sample_hz", None),
            "window_s": window, "window_fixed": fixed is not None, "rows": len(data.sweep)}


def figure_sweep(plt, data: ReportData):
    """Per swept row (a line of two panels: cross-scan, along-scan), the error at every
    sample against time from the row's start: (figure, caption), or None when the run swept
    nothing."""
    rows = row_tracks(data)
    if not rows:
        return None
    crit = data.criteria
    n = len(rows)
    fig, axes = plt.subplots(n, 2, figsize=(11, 1.3 + 1.7 * n), squeeze=False, sharex="col")
    notes: list[str] = []
    handles: dict = {}
    for i, rt in enumerate(rows):
        r = rt.row
        for j, (comp, key, label) in enumerate(_LIMITS):
            ax = axes[i][j]
            ax.set_gid(f"row:{r.repeat}/{r.row}:{comp}")
            lo, hi = rt.span
            # the turnarounds: before the row's start (run-up, from the previous row) and
            # after its end (run-down, to the next row)
            if lo < 0.0:
                handles["turn"] = ax.axvspan(lo, 0.0, color="0.85", lw=0, gid="turnaround",
                                             label="run-up / run-down and turnaround")
            if rt.end_s is not None and hi > rt.end_s:
                ax.axvspan(rt.end_s, hi, color="0.85", lw=0, gid="turnaround")
            for x in (0.0, rt.end_s):
                if x is not None:
                    ax.axvline(x, color="0.3", ls="--", lw=0.8, gid="turnaround-mark")
            for k, (o, c) in enumerate(rt.windows):
                handles["win"] = ax.axvspan(o, c, color="tab:green", alpha=0.15, lw=0,
                                            gid="window", label="frame windows")
            top = 0.0
            seen: list[np.ndarray] = []   # the samples inside the row set the scale
            end = rt.end_s if rt.end_s is not None else hi
            for tr, color, name in ((rt.enc, "tab:blue", "encoders"),
                                    (rt.truth, "tab:orange", "truth sensor")):
                if tr is None or tr.t.size == 0:
                    continue
                y, t = getattr(tr, comp), tr.t - r.t_row0
                (h,) = ax.plot(t, y, ".-", ms=2, lw=0.7, color=color,
                               gid=f"track:{name}", label=f"{name} (each sample)")
                handles[name] = h
                y_in = y[(t >= 0.0) & (t <= end) & np.isfinite(y)]
                if y_in.size:
                    seen.append(y_in)
                    top = max(top, float(np.max(np.abs(y_in))))
            if rt.enc is None and rt.truth is None:
                ax.text(0.5, 0.5, "no track: the logged rig or scene no longer loads",
                        transform=ax.transAxes, ha="center", va="center", fontsize=8)
            lim = getattr(crit, key, None) if crit is not None else None
            off = ""
            if lim is not None:
                if top > 0 and lim > OFF_SCALE * top:   # noted in the title, off the data
                    note = f"{key} {lim:g} µrad: off the scale"
                    off = f"; limit {lim:g} µrad off the scale"
                    if note not in notes:
                        notes.append(note)
                else:
                    for s in (1.0, -1.0):
                        handles["lim"] = ax.axhline(s * lim, color="tab:red", lw=1.0,
                                                    gid=f"limit:{key}", label="± limits")
            ax.axhline(0.0, color="0.5", lw=0.5)
            ax.grid(alpha=0.3)
            if seen:   # the run-up's samples (accelerating: far off the line) are clipped
                ys = np.concatenate(seen + ([np.array([-lim, lim])] if lim is not None
                                            and not (top > 0 and lim > OFF_SCALE * top) else []))
                y0, y1 = min(float(ys.min()), 0.0), max(float(ys.max()), 0.0)
                pad = 0.15 * (y1 - y0) if y1 > y0 else 1.0
                ax.set_ylim(y0 - pad, y1 + pad)
            ax.set_ylabel(f"{label} (µrad)", fontsize=8)
            ax.set_title(f"repeat {r.repeat} row {r.row} ({'E' if r.direction > 0 else 'W'}-ward, "
                         f"N/S {r.ns * _DEG:.2f}°): {label}{off}", fontsize=8,
                         color="tab:red" if off else "black")
            if off:
                ax.title.set_gid(f"off-scale:{key}")
            ax.tick_params(labelsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("time from the row's start (s, rig clock)")
    order = [k for k in ("encoders", "truth sensor", "win", "turn", "lim") if k in handles]
    fig.legend([handles[k] for k in order], [handles[k].get_label() for k in order],
               loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=len(order), fontsize=8)
    fig.suptitle("Cross-scan and along-scan error along each row")
    who = "encoders' (blue)" + (" and truth sensor's (orange)" if any(rt.truth is not None for rt in rows) else "")
    cap = (f"Each row's cross-scan (left) and along-scan (right) error at every sample, the {who}, "
           "against time from the row's start (the trigger crossing), in µrad from the ideal "
           "constant-rate line; green bands are the frame windows, grey the run-up, run-down and "
           "turnaround between rows (dashed: the row's start and end), red lines the ± "
           "max_cross_scan_urad / max_along_scan_urad limits; the vertical scale is the row's own, so the "
           "run-up's samples, far off the line while accelerating, are cut off (the along-scan limit judges each "
           "window's opening, the cross-scan limit its largest sample)"
           + (f" ({'; '.join(notes)})" if notes else "") + ".")
    return fig, cap
