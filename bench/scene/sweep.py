"""Continuous E/W sweeps (``[scan] pattern = "sweep"``): rows of a plan as fly scans.

A row is a constant-rate sweep along a line of constant N/S optical angle, from the leading
edge of its first frame (``ew0``) to the trailing edge of its last (``ew1``), at the scene's
optical rate. The E/W axis runs one move at a set speed (:meth:`drivers.base.Axis.move_to`
with ``speed``): it accelerates over the run-up before ``ew0`` (the ramp ``v²/2a`` plus
:data:`RUNUP_CRUISE_S` of cruise, for the mirror's ringing after the ramp to decay), cruises
through the row and decelerates over the run-down past ``ew1``. Its speed is the row's mean
mechanical rate, ``|α(ew1) − α(ew0)| / T``: the model's α along the line is not exactly
linear in ew, so the optical rate wanders by what that costs (it shows as along-scan error).

Moving the E/W axis alone traces a straight optical line only in x45 mode. Elsewhere
(planar, y45, a general or calibrated gimbal) the N/S angle β that holds the line changes
along the row (the model's inverse along it, :attr:`Row.path_beta`), and the N/S axis is
streamed with it: re-targeted at every sample tick to where the line will be one tick later,
at the speed that gets it there (:mod:`bench.run.flyscan`). Where the N/S drive cannot take a
move speed (its driver's ``speed_for`` refuses: a Modbus profile without ``[speed]``), it
stands through each row at the middle of the β the line needs (:func:`hold_ns`): the mirror
draws a curve, not the line, and the plan and the run say so, with each row's largest N/S
departure (``Row.held_drift``); cross-scan error is still measured against the straight
line. Where the E/W drive cannot take one, the engine steps the rows frame to frame
(:func:`stepped_fallback`), with a warning.

Frames are windows of the row: frame j's window is ``integration_s`` long and centred on
the time the ideal line crosses the frame's centre. Rows alternate direction (the plan's
serpentine order); between rows both axes step to the next row's run-up start and settle by
the scene's settle rule.

Checked before the first move (InputError naming the scene key): a rate above what the E/W
axis can do, a run-up or run-down beyond a soft limit, a ``sample_hz`` that the links cannot
carry (the encoders' batched read, and the N/S set-point when it is streamed, must fit in one
sample period: :mod:`bench.scene.buscost`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from bench.errors import InputError
from bench.scene import grid
from bench.scene.motion import Profile
from bench.scene.scene_schema import RATE_DEFAULT_SHARE

RUNUP_CRUISE_S = 0.02      # cruise before the row (and after it) beyond the ramp, s
PATH_STEP = math.radians(0.02)  # optical spacing of the line's inverse samples (rad)
TICK_LOAD_MAX = 0.8        # a sample tick's transactions may fill this share of its period
HOLD_MARGIN_PERIODS = 1.5  # a flying turnaround's hold past the encoder rule's samples (ringing)
_DEG = math.pi / 180.0


@dataclass(frozen=True)
class Row:
    """One E/W row of a sweep plan. Optical angles in rad, mechanical in steps, times in s
    from the row's start (the ideal line at ``ew0``)."""

    repeat: int
    row: int
    frames: tuple[int, ...]          # indices into plan.frames, in sweep order
    direction: int                   # +1: ew increasing, -1: decreasing
    ns: float                        # the line's N/S optical angle
    ew0: float                       # row start (first frame's leading edge)
    ew1: float                       # row end (last frame's trailing edge)
    rate: float                      # optical rad/s (> 0)
    speed: float                     # E/W steps/s through the row
    accel: float                     # E/W steps/s² (the rig's)
    runup: float                     # E/W steps from the run-up start to ew0 (and ew1 to the end)
    start: tuple[int, int]           # run-up start pose (ns, ew) steps
    end_ew: int                      # run-down end, E/W steps
    alpha0: float                    # E/W steps at ew0 (float)
    path_ew: np.ndarray = field(repr=False)      # optical ew samples along the line
    path_beta: np.ndarray = field(repr=False)    # N/S steps holding the line there (float)
    path_alpha: np.ndarray = field(repr=False)   # E/W steps there (float)
    windows: tuple[tuple[float, float], ...] = ()  # per frame (t_open, t_close) from row start
    centres: tuple[float, ...] = ()  # per frame, time the line crosses its centre
    held_drift: float | None = None  # N/S held (it cannot be streamed): the curve's largest
    #                                  N/S optical departure from the line over the row (rad)

    @property
    def duration(self) -> float:
        """Time from ew0 to ew1 (s)."""
        return abs(self.ew1 - self.ew0) / self.rate

    @property
    def streams_ns(self) -> bool:
        """True when the N/S axis must move along the row to hold the line (>= 1 step)."""
        lo, hi = sorted((self.start[1], self.end_ew))
        inside = (self.path_alpha >= lo) & (self.path_alpha <= hi)
        return bool(inside.any() and np.ptp(self.path_beta[inside]) >= 1.0)

    @property
    def lead_s(self) -> float:
        """From the E/W command (standing at the run-up start) to the row start."""
        return self.runup / self.speed + self.speed / (2.0 * self.accel)

    @property
    def total_s(self) -> float:
        """From the E/W command to rest at the run-down end."""
        return 2.0 * self.lead_s + self.duration

    def ideal_ew(self, t):
        """The ideal line's E/W optical angle at ``t`` s from the row start."""
        return self.ew0 + self.direction * self.rate * np.asarray(t, dtype=float)

    def ew_steps_at(self, t: float) -> float:
        """Where the E/W axis's profile puts it ``t`` s from the row start (steps, float):
        ramp, cruise, ramp, from the run-up start."""
        s = 1.0 if self.end_ew >= self.start[1] else -1.0
        v, a = self.speed, self.accel
        tc = t + self.lead_s                    # from the command
        ramp = v / a
        total = self.total_s
        if tc <= 0.0:
            d = 0.0
        elif tc < ramp:
            d = 0.5 * a * tc * tc
        elif tc <= total - ramp:
            d = 0.5 * v * ramp + v * (tc - ramp)
        elif tc < total:
            left = total - tc
            d = abs(self.end_ew - self.start[1]) - 0.5 * a * left * left
        else:
            d = abs(self.end_ew - self.start[1])
        return self.start[1] + s * d

    def beta_at_alpha(self, alpha_steps: float) -> float:
        """N/S steps holding the line where the E/W axis is at ``alpha_steps``."""
        a, b = self.path_alpha, self.path_beta
        if a[-1] < a[0]:
            a, b = a[::-1], b[::-1]
        return float(np.interp(alpha_steps, a, b))


def _rows_of(plan) -> list[tuple[int, int, list[int]]]:
    """(repeat, row, frame indices) of each E/W row in plan order (image frames only)."""
    out: list[tuple[int, int, list[int]]] = []
    for i, f in enumerate(plan.frames):
        if f.kind != "image":
            continue
        if out and out[-1][0] == f.repeat and out[-1][1] == f.row and out[-1][2][-1] == i - 1:
            out[-1][2].append(i)
        else:
            out.append((f.repeat, f.row, [i]))
    return out


def default_rate(plan) -> float:
    """Optical rad/s of a sweep scene without ``rate_deg_s``: :data:`RATE_DEFAULT_SHARE` of
    the fastest the E/W axis can sweep the plan's rows (the steepest dα/dew of them)."""
    rig = plan.rig
    ax = rig.axes["ew"]
    slope = 0.0
    for _rep, _row, idx in _rows_of(plan):
        fr = [plan.frames[i] for i in idx]
        if len(fr) > 1 and fr[-1].ew != fr[0].ew:
            slope = max(slope, abs((fr[-1].alpha - fr[0].alpha) / (fr[-1].ew - fr[0].ew)))
    if slope == 0.0:
        slope = 0.5            # single-frame rows: the planar mirror's nominal half angle
    return RATE_DEFAULT_SHARE * ax.max_speed / ax.steps_per_rad / slope


def scene_rate(plan) -> float:
    """The plan's sweep rate, optical rad/s (the scene's, or :func:`default_rate`)."""
    r = getattr(plan.scene, "rate", None)
    return float(r) if r is not None else default_rate(plan)


def integration_s(plan, rate: float) -> float:
    """A frame's window (s): the scene's ``frame.integration_s``, else one frame width's
    crossing time."""
    v = getattr(plan.scene, "integration_s", None)
    return float(v) if v is not None else plan.scene.frame_ew / rate


def plan_rows(plan) -> list[Row]:
    """The rows of a sweep plan, checked against the rig (InputError naming the scene key)."""
    scene, rig = plan.scene, plan.rig
    rate = scene_rate(plan)
    win = integration_s(plan, rate)
    ew_ax, ns_ax = rig.axes["ew"], rig.axes["ns"]
    rows = []
    for rep, row_i, idx in _rows_of(plan):
        fr = [plan.frames[i] for i in idx]
        d = 1 if (len(fr) < 2 or fr[-1].ew >= fr[0].ew) else -1
        if len(fr) == 1:    # one frame: run the row's parity direction (even rows eastwards)
            d = 1 if row_i % 2 == 0 else -1
        ns = fr[0].ns
        ew0 = fr[0].ew - d * scene.frame_ew / 2.0
        ew1 = fr[-1].ew + d * scene.frame_ew / 2.0
        T = abs(ew1 - ew0) / rate
        # the line, generously beyond both ends (the run-up is found on it below)
        span = abs(ew1 - ew0)
        ext = max(4.0 * _DEG, span)
        n = int(math.ceil((span + 2 * ext) / PATH_STEP)) + 1
        pew = ew0 - d * ext + d * np.linspace(0.0, span + 2 * ext, n)
        b, a = grid.inverse_chain(scene.mirror, pew, np.full(n, ns), (fr[0].beta, fr[0].alpha))
        ok = np.isfinite(b) & np.isfinite(a)
        pb, pa = _steps(ns_ax, b[ok]), _steps(ew_ax, a[ok])
        pew = pew[ok]
        a0 = float(np.interp(0.0, d * (pew - ew0), pa))
        a1 = float(np.interp(0.0, d * (pew - ew1), pa))
        speed = abs(a1 - a0) / T if T > 0 else 0.0
        key = f"{scene.path}:scan.rate_deg_s"
        if speed > ew_ax.max_speed:
            raise InputError(
                f"rate {math.degrees(rate):.4g} optical deg/s needs the E/W axis at {speed:.0f} "
                f"steps/s on row {row_i} (ns {math.degrees(ns):.3f} deg), above its max_speed "
                f"{ew_ax.max_speed:g} steps/s", key)
        accel = float(ew_ax.accel)
        runup = speed * speed / (2.0 * accel) + speed * RUNUP_CRUISE_S
        s = 1.0 if a1 >= a0 else -1.0
        a_start, a_end = a0 - s * runup, a1 + s * runup
        lo, hi = (_steps(ew_ax, lim) for lim in ew_ax.soft_limits)
        lo, hi = min(lo, hi), max(lo, hi)
        for what, val in (("run-up", a_start), ("run-down", a_end)):
            if not lo <= val <= hi:
                raise InputError(
                    f"row {row_i} (ns {math.degrees(ns):.3f} deg): its {what} at "
                    f"{math.degrees(rate):.4g} deg/s needs the E/W axis at {val:.0f} steps, "
                    f"beyond its soft limits [{lo:.0f}, {hi:.0f}]", key)
        pa_sorted = pa if pa[-1] >= pa[0] else pa[::-1]
        pb_sorted = pb if pa[-1] >= pa[0] else pb[::-1]
        if not (pa_sorted[0] <= min(a_start, a_end) and max(a_start, a_end) <= pa_sorted[-1]):
            raise InputError(f"row {row_i} (ns {math.degrees(ns):.3f} deg): the line is out of "
                             f"the mirror's reach over the run-up or run-down", key)
        inside = (pa_sorted >= min(a_start, a_end)) & (pa_sorted <= max(a_start, a_end))
        nlo, nhi = (_steps(ns_ax, lim) for lim in ns_ax.soft_limits)
        if np.any(pb_sorted[inside] < min(nlo, nhi)) or np.any(pb_sorted[inside] > max(nlo, nhi)):
            raise InputError(f"row {row_i} (ns {math.degrees(ns):.3f} deg): holding the line "
                             f"needs the N/S axis beyond its soft limits", key)
        b_start = float(np.interp(a_start, pa_sorted, pb_sorted))
        centres = tuple(abs(f.ew - ew0) / rate for f in fr)
        windows = tuple((c - win / 2.0, c + win / 2.0) for c in centres)
        rows.append(Row(rep, row_i, tuple(idx), d, ns, ew0, ew1, rate, speed, accel, runup,
                        (int(round(b_start)), int(round(a_start))), int(round(a_end)), a0,
                        pew, pb, pa, windows, centres))
    rows = _extend_rundowns(rows, (lo, hi))
    if ns_hold_reason(rig) is not None:
        rows = [hold_ns(r, scene.mirror, ns_ax, ew_ax) for r in rows]
    return rows


def ns_hold_reason(rig) -> str | None:
    """Why the N/S axis cannot be streamed along a row (its driver takes no move speed:
    ``speed_for`` refuses, known from the rig's configuration alone), or None when it can."""
    from drivers.errors import UnsupportedCommand
    from drivers.registry import driver_class

    ax = rig.axes["ns"]
    try:
        driver_class(ax.driver, "axis").speed_for(dict(ax.params), 0.5 * float(ax.max_speed),
                                                  name="axes.ns")
    except UnsupportedCommand as exc:
        return exc.message
    except (ValueError, TypeError):
        return None   # (an unknown driver or bad params: refused where the rig is opened)
    return None


def hold_ns(row: Row, mirror, ns_ax, ew_ax) -> Row:
    """The row with the N/S axis standing through it (it cannot be streamed): at the middle
    of the β the line needs between the row's start and end, so that the curve the mirror
    draws departs from the line by as little as it can either way; ``held_drift`` is that
    departure (the model's N/S optical angle along the row at the held β, against the
    line's). A row that needs no N/S motion is returned as it is."""
    if not row.streams_ns:
        return row
    import dataclasses

    lo, hi = sorted((row.alpha0, _alpha_at_ew(row, row.ew1)))
    inside = (row.path_alpha >= lo) & (row.path_alpha <= hi)
    if not inside.any():   # (a line shorter than the path's spacing: its nearest samples)
        inside = np.abs(row.path_alpha - row.alpha0) <= np.min(np.abs(row.path_alpha - row.alpha0))
    b_in = row.path_beta[inside]
    b_hold = 0.5 * (float(np.min(b_in)) + float(np.max(b_in)))
    a_rad = row.path_alpha[inside] / ew_ax.steps_per_rad + ew_ax.home
    b_rad = b_hold / ns_ax.steps_per_rad + ns_ax.home
    ns_curve = mirror.forward(np.full(a_rad.shape, b_rad), a_rad).ns
    drift = float(np.max(np.abs(np.asarray(ns_curve) - row.ns)))
    return dataclasses.replace(row, path_beta=np.full(row.path_beta.shape, b_hold),
                               start=(int(round(b_hold)), row.start[1]), held_drift=drift)


def held_note(plan, rows: list[Row]) -> str | None:
    """The warning of a plan whose N/S axis stands through its rows (None when it streams or
    need not move): why, and the largest departure of the curves from their lines."""
    held = [r for r in rows if r.held_drift is not None]
    if not held:
        return None
    worst = max(held, key=lambda r: r.held_drift or 0.0)
    return (f"the N/S axis cannot be streamed ({ns_hold_reason(plan.rig)}): it stands through "
            f"each row, so {len(held)} of {len(rows)} rows are curves, not lines: up to "
            f"{(worst.held_drift or 0.0) * 1e6:.0f} µrad of N/S departure from the line (row "
            f"{worst.row}); cross-scan error is measured against the straight lines")


def _alpha_at_ew(row: Row, ew: float) -> float:
    """E/W steps where the line is at optical ``ew``."""
    order = np.argsort(row.path_ew)
    return float(np.interp(ew, row.path_ew[order], row.path_alpha[order]))


def _extend_rundowns(rows: list[Row], limits) -> list[Row]:
    """A row followed by one running the other way ends its run-down far enough out that the
    axis, reversing there, still has the next row's whole run-up before its start (rows of
    different lengths: the next may start beyond this one's end), within the soft limits;
    the turnaround is then one move (:func:`turnaround`)."""
    import dataclasses

    out = list(rows)
    for i in range(len(rows) - 1):
        r, n = rows[i], rows[i + 1]
        if r.direction == n.direction or r.repeat != n.repeat:
            continue
        s = 1.0 if r.end_ew >= r.alpha0 else -1.0          # this row's mechanical direction
        need = n.alpha0 + s * n.runup                      # the next run-up's far end
        if (need - r.end_ew) * s <= 0.0:
            continue
        end = int(math.ceil(need) if s > 0 else math.floor(need))
        if limits[0] <= end <= limits[1]:
            out[i] = dataclasses.replace(r, end_ew=end)
    return out


def at_speed(row: Row, speed: float) -> Row:
    """``row`` as the E/W drive runs it at ``speed`` steps/s (its speed units' resolution):
    the optical rate scaled by ``speed / row.speed``, the windows (their length kept) centred
    where that line crosses the frames' centres. The ideal line of the along-scan error is
    then the one the drive can run; the engine warns how far it is from the rate asked."""
    import dataclasses

    if speed == row.speed:
        return row
    rate = row.rate * speed / row.speed
    centres = tuple(c * row.rate / rate for c in row.centres)
    half = tuple(0.5 * (w[1] - w[0]) for w in row.windows)
    return dataclasses.replace(row, rate=rate, speed=speed, centres=centres,
                               windows=tuple((c - h, c + h) for c, h in zip(centres, half)))


def standing_profile(row: Row, t_cmd: float, speed: float | None = None) -> Profile:
    """The E/W profile of a row started standing at its run-up start, commanded at ``t_cmd``."""
    return Profile(t_cmd, row.start[1], 0.0, row.end_ew, row.speed if speed is None else speed,
                   row.accel)


def reverses_into(prev: Row, row: Row) -> bool:
    """True when ``row`` can start where ``prev``'s run-down ends: the rows run opposite ways
    and that point leaves ``row``'s whole run-up before its start (:func:`_extend_rundowns`
    sees to it within the soft limits). The turnaround is then the N/S step, commanded as
    ``prev``'s last window closes, while the E/W axis runs down; the E/W axis reverses from
    rest at once, with no settle wait (the N/S settle is judged on the samples before the
    row's start: :mod:`bench.run.flyscan`)."""
    if prev.direction == row.direction or prev.repeat != row.repeat:
        return False
    s = 1.0 if row.end_ew >= row.alpha0 else -1.0
    return (row.alpha0 - prev.end_ew) * s >= row.runup - 0.5


def flying_hold(settle, stable_samples: int, period: float) -> float:
    """How long after a flying turnaround's N/S step ends (as predicted) the next row may
    start so that the settle rule can pass; the engine judges it on the samples
    (:meth:`bench.run.flyscan.SweepCycle._flying_settled`), nothing here is assumed settled.
    Samples come every ``period``: the first after the step's end within one period, the
    step seen done (two samples still on the line) at the next, so within two periods, then
    the rule's ``dwell_s``. The encoder rule also wants its ``stable_samples`` (at least 2)
    on the line before the start, the first within a period of the end, the last
    ``stable_samples - 1`` periods later, and then :data:`HOLD_MARGIN_PERIODS` periods more,
    for the mirror's ringing after the step's last ramp to fall within the rule's counts:
    measured on x45 sweeps (their N/S stands on the line, so only the ringing can fail the
    rule; 27 runs: nine scenes on the three simulated rigs), a quarter of a period left
    first frames flagged on every rig, one period on two of them, one and a half periods
    in one run of the 27, as the hold it replaces did. At 50 Hz with 3 stable samples:
    90 ms; it was dwell + 3 samples + 2 periods, 105 ms (the dwell counted after the
    samples it overlaps, and the step seen done a period late counted again)."""
    need = 2.0 * period + float(settle.dwell_s)
    if settle.kind == "encoder":
        need = max(need, max(2, int(stable_samples)) * period) + HOLD_MARGIN_PERIODS * period
    return need


def turnaround(prev: Row, row: Row, ns_from: float, t_cut: float, t_free: float, speed: float,
               ns_move_s, hold: float, period: float) -> tuple[float, int, float]:
    """A flying turnaround's schedule, from the cut (``prev``'s last window closed, the N/S
    at ``ns_from`` steps): ``(t_go, beta0, t_arrive)``: when the E/W axis reverses (when its
    run-down ends at ``t_free``, or later, so that ``row`` starts ``hold`` after the N/S
    step ends: :func:`flying_hold`), the N/S step's target and when it ends. The target is
    the line where the E/W will be at the first sample tick (every ``period`` from ``t_go``)
    at or after the step's end, when the engine's loop takes the N/S along the line: it
    stands there from its end, the line coming to it. ``ns_move_s(i, dsteps)``: the N/S
    rest-to-rest move time."""
    lead = Profile(0.0, prev.end_ew, 0.0, row.end_ew, speed, row.accel).time_at(row.alpha0) or 0.0
    b = row.beta_at_alpha(prev.end_ew)
    t_arr = t_cut + ns_move_s(0, b - ns_from)
    b0 = int(round(b))
    for _ in range(2):
        t_go = max(t_free, t_arr + hold - lead)
        t_first = t_go + max(0.0, math.ceil((t_arr - t_go) / period - 1e-9)) * period
        x = Profile(t_go, prev.end_ew, 0.0, row.end_ew, speed, row.accel).x_at(t_first)
        b0 = int(round(row.beta_at_alpha(x)))
        t_arr = t_cut + ns_move_s(0, b0 - ns_from)
    return max(t_free, t_arr + hold - lead), b0, t_arr


def _steps(ax, angle):
    """Mechanical angle (rad) -> steps as floats (the axis's own to_steps rounds)."""
    return (np.asarray(angle, dtype=float) - ax.home) * ax.steps_per_rad


def check_sampling(plan, rows: list[Row]) -> None:
    """InputError (``scan.sample_hz``) when a sample tick's transactions do not fit in its
    period on a link: the batched encoder read, plus the N/S set-point when it is streamed
    on the same kind of link (:class:`bench.scene.buscost.BusCost`)."""
    from bench.scene.buscost import BusCost

    scene, rig = plan.scene, plan.rig
    hz = float(scene.sample_hz)
    period = 1.0 / hz
    cost = BusCost(rig)
    read_s = cost.encoder_read()
    streams = any(r.streams_ns for r in rows)
    cmd_s = cost.move_commands((rows[0].start[0], rows[0].start[1]))[0] if streams and rows else 0.0
    shared = _axis_shares_encoder_link(rig)
    tick = read_s + (cmd_s if shared else 0.0)
    worst = max(read_s, cmd_s if not shared else tick)
    if worst > TICK_LOAD_MAX * period:
        most = TICK_LOAD_MAX / worst
        raise InputError(f"sample_hz {hz:g} needs {worst * 1e3:.2f} ms of bus a tick (encoder "
                         f"reads{' and the N/S set-point' if streams else ''}), more than "
                         f"{TICK_LOAD_MAX:.0%} of its {period * 1e3:.2f} ms period; the rig's links "
                         f"carry at most {most:.0f} samples/s", f"{scene.path}:scan.sample_hz")


def _axis_shares_encoder_link(rig) -> bool:
    """True when the N/S drive and the encoders talk on the same kind of link (same bus)."""
    ns = rig.axes["ns"].driver
    enc = {e.driver for e in rig.encoders.values()}
    return (ns == "modbus-drive" and "modbus-encoder" in enc) or (ns == "cia402" and "cia406" in enc)


def stepped_fallback(rig_obj) -> str | None:
    """Why an open rig cannot sweep continuously (an axis whose driver cannot set a move's
    speed: ``supports_speed`` False), or None when it can. The engine then steps the rows
    frame to frame, reading each frame on arrival, and says so in a warning."""
    for role in ("ew",):     # (an N/S axis without a speed stands through the rows: hold_ns)
        ax = rig_obj.axes[role]
        if not getattr(ax, "supports_speed", False):
            why = getattr(ax, "speed_unsupported_reason", None) or "its driver cannot set a move's speed"
            return (f"the {role} axis ({type(ax).__name__}) cannot sweep: {why}; the rows are "
                    f"stepped frame to frame (each frame read on arrival, no settle inside a "
                    f"row), not swept at a constant rate")
    return None


def schedule(plan, rows: list[Row]) -> list[tuple[str, object]]:
    """The run's order: ("frame", f) for the step-stare frames (space looks), ("row", r) at
    each row's first frame (the engine's order, bench.run.engine)."""
    row_of = {i: r for r in rows for i in r.frames}
    out: list[tuple[str, object]] = []
    seen: set[int] = set()
    for i, f in enumerate(plan.frames):
        r = row_of.get(i)
        if r is None:
            out.append(("frame", f))
        elif id(r) not in seen:
            seen.add(id(r))
            out.append(("row", r))
    return out
