"""One row of a continuous E/W sweep (fly scan): run-up, constant-rate sweep with capture,
run-down (the engine's :class:`~bench.run.engine.Engine` is a :class:`SweepCycle`; the rows
are :func:`bench.scene.sweep.plan_rows`'s).

Per row:

1. Both axes step to the row's run-up start and settle by the scene's settle rule (the
   serpentine turnaround: the N/S step to the next row).
2. The truth sensor starts its continuous output (when its driver ``streams``).
3. The E/W axis gets one move to the run-down end at the row's speed
   (:meth:`drivers.base.Axis.move_to` with ``speed``, as the drive will run it:
   ``quantize_speed``).
4. Sample ticks at ``scan.sample_hz`` on the rig clock, from the command until both
   encoders sampled at or after the last window's close (timed, as the frames are, from the
   encoders' crossing of the row start; when the close falls between two ticks, one read is
   taken at it, so that the row, and a flying turnaround's N/S step, end at the close and
   not up to a period later): each tick reads the encoders (one
   batched read: their readings carry the rig-clock time the devices sampled) and what the
   truth stream sent since the last tick, and, when the row needs it (planar, y45, general
   gimbals), re-targets the N/S axis to where the line will be one tick later, at the speed
   that gets it there on time (not on the last tick: what follows moves it).
5. A flying turnaround into the next row (:mod:`bench.run.flyturn`), or both axes stand
   (polled) and the stream stops; the encoders are read standing for the lost-step check.
6. The row's trigger time ``t_row0`` is when the encoders' optical E/W angle crossed the
   row's start ``ew0`` (interpolated; the profile's prediction when the track does not
   cross it): the detector windows are timed from it, as an imager times its pixels from
   the mirror's position. The streams are published (:class:`bench.run.events.RowSwept`,
   committed to the log's ``sweep_rows``), then each frame not logged before, its window's
   figures computed by :mod:`bench.analysis.sweep`.

A frame's record: the classic pointing errors at its window's centre (encoder counts and truth
interpolated to that time, the commanded pose the profile's there), the window figures of
both sources, ``t_moved``/``t_read`` its window's open and close, ``t_start`` the previous
frame's ``t_read`` (a row's first frame: when its turnaround began), and a row's last frame
ends at the run-down's end, so that the frame times add up to the scan time, turnarounds
included. Pause is asked between rows; a stop during a row decelerates at once (the engine
stops every axis) and the row's frames are not logged: a resume re-sweeps it from its run-up.
"""
from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from bench.analysis import sweep as sw
from bench.analysis.compare import compare_frame
from bench.run import events as ev
from bench.run.flyturn import TurnaroundCycle
from drivers.base import move_axes, read_encoders
from drivers.errors import ConfigurationError

NS_MIN_SPEED_SHARE = 0.002   # slowest N/S re-target speed, share of max_speed (never 0)
NS_LOOP_GAIN = 0.5           # share of the N/S lag behind the line closed per sample tick
NS_LOOP_KI = 0.1             # share of the lag added to the loop's integral term per tick
TRUTH_TAIL_S = 0.2           # at most this long for the truth stream to pass a row's last window
CLOSE_READS_MAX = 3          # reads between ticks at a row's last close (bounded: a clock that
                             # does not move while a driver reads cannot loop there)


class SweepCycle(TurnaroundCycle):
    """The fly-scan half of the engine (state set up by :class:`~bench.run.engine.Engine`)."""

    # (what TurnaroundCycle declares of the engine, and:)
    cfg: Any
    axes: list
    _enc_minus_cmd: tuple[float, float]
    _pos: tuple[int, int] | None

    # provided by the engine / FrameCycle
    def _publish(self, event) -> None:  # pragma: no cover
        raise NotImplementedError

    def _approach(self, targets) -> float:  # pragma: no cover
        raise NotImplementedError

    def _settle(self, fr, t_moved):  # pragma: no cover
        raise NotImplementedError

    def _lost_steps(self, targets, readings):  # pragma: no cover
        raise NotImplementedError

    def _predicted_end(self, targets, commanded) -> float:  # pragma: no cover
        raise NotImplementedError

    def _wait_arrival(self, targets, start: float, what: str | None = None) -> float:  # pragma: no cover
        raise NotImplementedError

    def _event(self, kind: str, message: str) -> None:  # pragma: no cover
        raise NotImplementedError

    # -- one row ---------------------------------------------------------------------------
    def _row_speed(self, row) -> float:
        """The E/W speed the drive will run for the row (its speed units' resolution)."""
        q = getattr(self.axes[1], "quantize_speed", None)
        return float(q(row.speed)) if q is not None else float(row.speed)

    def _sweep_row(self, row, frames, t_prev: float | None, nxt=None):
        """Sweep one row; returns the records of its frames (all of them, in sweep order).
        ``nxt``: the row that follows (None: a step-stare frame or the end). When the run-down
        leaves it room, the turnaround is one E/W move into ``nxt`` (decelerate, reverse, run
        up: :func:`bench.scene.sweep.turnaround`) while the N/S axis steps to its line,
        and ``nxt`` starts from that move; else both axes go to its run-up start and settle."""
        from bench.scene import sweep as plan_sweep

        ns_ax, ew_ax = self.axes
        first = frames[row.frames[0]]
        t_start = self._now() if t_prev is None else t_prev
        period = 1.0 / float(self.scene.sample_hz)
        fly = getattr(self, "_flying", None)
        self._flying = None
        settle_note = None
        if fly is not None and fly[0] is row:   # reversing from the last row's run-down end
            _row, t_go, from_ew, last_ns, pre, t_ns_end = fly
            left = t_go - self._now()       # (a pause in between: the axes stood since)
            if left > 0:
                self._sleep(left)
            speed = self._row_speed(row)
            t_b = self._now()
            self._dev(ew_ax.move_to, int(row.end_ew), speed)
            t_c = 0.5 * (t_b + self._now())
            prof = plan_sweep.Profile(t_c, from_ew, 0.0, row.end_ew, speed, row.accel)
            t_ns_arrive = pre[4]
            # the N/S follows the line from the step's predicted end (seen done or not: the
            # settle rule judges it on the samples before the row's start)
            ns_from = t_ns_end
        else:
            self._stream(True)              # lines before the row: its first window is bracketed
            if self._pos == tuple(row.start):
                t_moved = self._now()
            else:
                t_moved = self._approach(row.start)
            self._settle(_Settled(first), t_moved)
            speed = self._row_speed(row)
            t_b = self._now()
            self._dev(ew_ax.move_to, int(row.end_ew), speed)
            t_c = 0.5 * (t_b + self._now())   # the drive started while its command was on the bus
            prof = plan_sweep.standing_profile(row, t_c, speed)
            last_ns, ns_from, t_ns_arrive = row.start[0], -math.inf, None
            pre = ([], [], [], [], None)
        t_pred0 = prof.time_at(row.alpha0)
        if t_pred0 is None:
            t_pred0 = t_c + row.lead_s
        enc_t: list[float] = pre[0]
        enc_tn: list[float] = pre[1]
        enc_ns: list[int] = pre[2]
        enc_ew: list[int] = pre[3]
        flying = fly is not None and fly[0] is row
        tr: list = list(getattr(self, "_pending_truth", []))
        ns_streams = row.streams_ns
        ns_cfg = self.cfg.axes["ns"]
        ns_min = NS_MIN_SPEED_SHARE * ns_cfg.max_speed
        ns_floor = self._slowest_speed(ns_ax, ns_min) if ns_streams else ns_min
        run = plan_sweep.at_speed(row, speed)      # the row as the drive runs it
        t_last_window = t_pred0 + max(w[1] for w in run.windows)
        streaming = self._streaming
        ns_delay = 0.0
        ints = getattr(self, "_ns_int", None)   # the N/S loop's integral terms (steps) by the
        if ints is None:                        # direction it runs along a line, over the run
            ints = self._ns_int = {1: 0.0, -1: 0.0}
        t_close: float | None = None
        k = 0
        at_close: float | None = None       # this read is one at the close (not a tick)
        extra = 0                           # reads taken at the close so far
        while True:
            self._stop_now()
            rd = self._dev(read_encoders, self.encoders)
            enc_t.append(rd[1].t)            # each encoder's sampling instant
            enc_tn.append(rd[0].t)
            enc_ns.append(int(rd[0].counts))
            enc_ew.append(int(rd[1].counts))
            if streaming:
                tr.extend(self._dev(self.truth.read_stream))
            if at_close is None:                # a tick's read: the next tick
                k += 1
                t_k = t_c + k * period
            now = self._now()
            if flying and t_ns_arrive is None and self._ns_on_line(
                    row, (enc_t, enc_ns, enc_ew, enc_tn), t_pred0, now):
                t_ns_arrive = now            # the step is seen done by its encoder
            done = False
            t_seen = min(rd[0].t, rd[1].t)      # both encoders sampled by then
            if t_seen >= t_last_window - period:
                # the close as the frames will time it (from the encoders' crossing of the
                # row start), from the samples so far, again at each read near it; done once
                # both encoders sampled at or after it: the last window is bracketed
                t_close = self._close_seen(run, t_pred0, (enc_t, enc_ns, enc_ew, enc_tn))
                done = t_seen >= t_close
            if ns_streams and now >= ns_from and not done and at_close is None:
                # (the row's end: the step next; the read at the close is no tick of the loop)
                # a PI position loop at the tick rate: close the gap between where the
                # encoder says the N/S axis is and where the line will be one period after
                # this command takes effect (its link's delay, as the last command took), at
                # the speed that does it in one period; the set-point leads by the distance
                # the drive would brake over, so that it cruises into the next command. The
                # integral term takes out the lag a proportional loop keeps: the backlash
                # between motor and shaft (the encoder is on the shaft: 20 µrad on the
                # simulated rigs) and any shortfall of the drive's speed, some 40 counts on
                # every simulated rig without it. One integral per direction the N/S runs
                # along a line (the backlash takes the other side when it turns), kept from
                # row to row, so that a row starts with what the last one that way learnt;
                # it integrates from the row's start on (the run-up's catching up after a
                # turnaround, hundreds of counts, would wind it up and overshoot the row)
                t_eff = now + ns_delay
                line = row.beta_at_alpha(prof.x_at(t_eff))
                here = self._ns_steps(rd[0].counts) + (line - row.beta_at_alpha(prof.x_at(rd[0].t)))
                step = row.beta_at_alpha(prof.x_at(t_eff + period)) - line   # the line's advance
                d = 1 if step >= 0 else -1
                if now >= t_pred0:
                    ints[d] += NS_LOOP_KI * (line - here)
                move = step + NS_LOOP_GAIN * (line - here) + ints[d]           # and half the lag
                v = min(ns_cfg.max_speed, max(ns_min, abs(move) / period))
                if v < ns_floor:
                    v = ns_floor
                ahead = v * v / (2.0 * ns_cfg.accel) * (1.0 if move >= 0 else -1.0)
                tgt = int(round(here + move + ahead))
                if tgt != last_ns or abs(move) >= 1.0:
                    t_b = self._now()
                    self._dev(ns_ax.move_to, tgt, v)
                    ns_delay = 0.5 * (self._now() - t_b)
                    last_ns = tgt
            if done:
                break
            # the next tick, or the close when it comes first: a read there (or at once, when
            # a read ended past it before both encoders had sampled it), so that the loop ends
            # (and a flying turnaround's N/S step starts) at the close, not up to a period later
            close = t_last_window if t_close is None else t_close
            if close < t_k and extra < CLOSE_READS_MAX:     # at the close, or now when past it
                at_close = max(close, self._now())
                extra += 1
            else:
                at_close = None
            left = (t_k if at_close is None else at_close) - self._now()
            if left > 0:
                self._sleep(left)
        if flying:
            settle_note = self._flying_settled(row, t_ns_arrive, t_pred0, prof,
                                               (enc_t, enc_ns, enc_ew, enc_tn))
        if nxt is not None and plan_sweep.reverses_into(row, nxt):
            # the turnaround: the N/S step to the next line now, while the E/W runs down;
            # the next row reverses from the run-down's end (commanded when it is reached)
            # the N/S step goes to the next line where the E/W will be when it has settled;
            # the E/W reverses when its run-down ends, or later: so that the row starts once
            # the step has ended and the settle rule's samples can pass (its hold)
            t_b = self._now()
            t_go, b0, t_arr = plan_sweep.turnaround(row, nxt, last_ns, t_b, prof.t0 + prof.duration,
                                                    self._row_speed(nxt), self.scales.move_s,
                                                    self._settle_hold(), period)
            self._dev(ns_ax.move_to, b0)
            # sampled while the E/W runs down and the N/S steps, until the E/W reverses: the
            # next row's first samples, and this row's truth stream to its last window's end
            pre = self._sample_until(t_go, period, b0)
            self._flying = (nxt, t_go, float(row.end_ew), b0, pre, t_arr)
            ends = None
            self._pos = None
        elif nxt is not None:                # both axes to the next run-up start, standing
            ends = (int(nxt.start[0]), int(nxt.start[1]))
            # from where the profile puts the E/W axis now (still moving: the prediction is
            # the rest-to-rest one, as the estimate's; polls take up the rest)
            self._pos = (last_ns, int(round(prof.x_at(self._now()))))
            if self._dev(move_axes, self.axes, list(ends)):
                commanded = [self._now()] * 2
            else:
                commanded = []
                for a, e in zip(self.axes, ends):
                    self._dev(a.move_to, e)
                    commanded.append(self._now())
            self._wait_standing(ends, self._predicted_end(ends, commanded))
        else:
            ends = (last_ns, int(row.end_ew))
            self._wait_standing(ends, prof.t0 + prof.duration)
        if streaming:
            tr.extend(self._dev(self.truth.read_stream))
        if self._flying is not None:        # the turnaround's truth lines: both rows see them
            tr.extend(self._pending_truth)
        else:
            if streaming:                   # the stream past the last window's close
                t_wait = self._now() + TRUTH_TAIL_S
                while (not tr or tr[-1].t < t_last_window) and self._now() < t_wait:
                    self._sleep(period)
                    tr.extend(self._dev(self.truth.read_stream))
            self._pending_truth = []
            self._stream(False)
        t_end = self._now()
        standing = None
        if ends is not None:
            standing = self._dev(read_encoders, self.encoders)
            self._pos = ends
        if settle_note is not None:
            self._event("settle_timeout", settle_note)
        return self._row_records(run, frames, t_start, t_end, t_pred0, prof,
                                 (np.array(enc_t), np.array(enc_ns), np.array(enc_ew),
                                  np.array(enc_tn)),
                                 _truth_arrays(tr) if streaming else None, standing,
                                 settle_note is None)

    def _close_seen(self, row, t_pred0: float, enc) -> float:
        """When ``row``'s last window closes as its frames are timed: from the encoders'
        crossing of the row start in the samples so far (``t_pred0``, the profile's, when
        they have not crossed it)."""
        track = sw.encoder_track(row, t_pred0, self.scene.mirror, enc[0], enc[1], enc[2],
                                 self.scales, self._enc_minus_cmd, enc[3])
        return _crossing(track, row, t_pred0) + max(w[1] for w in row.windows)

    @property
    def _streaming(self) -> bool:
        return bool(getattr(self, "_stream_on", False))

    def _stream(self, on: bool) -> None:
        """Start or stop the truth sensor's continuous output (when its driver streams)."""
        if self.truth is None or not getattr(self.truth, "streams", False):
            return
        if on and not self._streaming:
            self._dev(self.truth.start_stream)
            self._stream_on = True
        elif not on and self._streaming:
            self._dev(self.truth.stop_stream)
            self._stream_on = False

    def _slowest_speed(self, ax, want: float) -> float:
        """The slowest speed at or above ``want`` that the drive can set (a drive whose speed
        comes in coarse units refuses less than one: Leadshine's whole rpm)."""
        q = getattr(ax, "quantize_speed", None)
        if q is None:
            return want
        v = want
        for _ in range(20):
            try:
                q(v)
                return v
            except ConfigurationError:
                v *= 1.5
        return v

    def _wait_standing(self, targets, t_pred_end: float) -> None:
        """Sleep to the predicted end, then poll both axes until they stand at ``targets``."""
        left = t_pred_end - self._now()
        if left > 0:
            self._sleep(left)
        self._wait_arrival(targets, self._now(), "sweep row")

    # -- the row's frames ------------------------------------------------------------------
    def _row_records(self, row, frames, t_start, t_end, t_pred0, prof, enc, truth, standing,
                     settled=True):
        sc = self.scales
        mirror = self.scene.mirror
        emc = self._enc_minus_cmd
        etrack = sw.encoder_track(row, t_pred0, mirror, enc[0], enc[1], enc[2], sc, emc, enc[3])
        t_row0 = _crossing(etrack, row, t_pred0)
        etrack = sw.encoder_track(row, t_row0, mirror, enc[0], enc[1], enc[2], sc, emc, enc[3])
        # the row's windows are judged on the stream as the row's line saw it (sw.row_truth);
        # the stream itself is published and logged as it came
        seen = (sw.row_truth(truth, t_row0 + min(w[0] for w in row.windows),
                             t_row0 + max(w[1] for w in row.windows), etrack)
                if truth is not None else None)
        ttrack = sw.truth_track(row, t_row0, *seen) if seen is not None else None
        self._publish(ev.RowSwept(t_end, first_of(frames, row).repeat, row.row, t_row0, row.rate,
                                  row.direction, row.ew0, row.ns, enc, truth))
        # lost steps, standing at the row's end (a flying turnaround: at the next standing end)
        lost = self._lost_steps(self._pos, standing) if standing is not None else (0.0, 0.0)
        thr = self.scene.lost_steps.threshold_counts
        if max(abs(x) for x in lost) > thr:
            from bench.run.motion import LostStepsAbort
            msg = (f"row {row.row}: encoders differ from commanded steps by {lost[0]:.0f} (ns) / "
                   f"{lost[1]:.0f} (ew) counts after the sweep, threshold {thr}")
            self._event("lost_steps", msg)
            raise LostStepsAbort(msg)
        recs = []
        prev_read = t_start
        n = len(row.frames)
        for j, fi in enumerate(row.frames):
            fr = frames[fi]
            w_open, w_close = (t_row0 + w for w in row.windows[j])
            t_mid = t_row0 + row.centres[j]
            a_cmd = prof.x_at(t_mid - t_row0 + t_pred0)
            b_cmd = row.beta_at_alpha(a_cmd)
            counts = sw.interp_at(t_mid, enc[0], _ns_at_ew_times(enc), enc[2])
            tru = sw.interp_at(t_mid, seen[0], seen[1], seen[2]) if seen is not None else None
            rec = {
                "repeat": int(fr.repeat), "idx": int(fr.index), "kind": fr.kind,
                "target_ew": float(fr.ew), "target_ns": float(fr.ns),
                "cmd_beta": sc.step_angle(0, b_cmd), "cmd_alpha": sc.step_angle(1, a_cmd),
                "cmd_steps_ns": int(round(b_cmd)), "cmd_steps_ew": int(round(a_cmd)),
                "lost_steps_ns": float(lost[0]), "lost_steps_ew": float(lost[1]),
                "settle_s": float(w_close - w_open),
                "t_start": float(prev_read), "t_moved": float(w_open),
                "t_read": float(t_end if j == n - 1 else w_close), "wall_time": time.time(),
            }
            ok = counts is not None
            if counts is not None:
                c_ns, c_ew = int(round(counts[0])), int(round(counts[1]))
                eb, ea = sc.count_angle(0, counts[0]), sc.count_angle(1, counts[1])
                rec.update({"enc_counts_ns": c_ns, "enc_counts_ew": c_ew,
                            "enc_beta": eb, "enc_alpha": ea})
                rec.update(compare_frame(
                    mirror, target_ew=fr.ew, target_ns=fr.ns, cmd_beta=rec["cmd_beta"],
                    cmd_alpha=rec["cmd_alpha"], enc_beta=eb, enc_alpha=ea,
                    truth=None if tru is None else (tru[0], tru[1]), sub_lon=self.scene.sub_lon,
                    mounting=getattr(self.cfg, "mounting", None), encoder_minus_commanded=emc))
            for prefix, track in (("enc", etrack), ("truth", ttrack)):
                figs = sw.window_figures(track, w_open, w_close) if track is not None else None
                if figs is None:
                    if prefix == "enc":
                        ok = False
                    continue
                for key, val in figs.items():
                    rec[f"{prefix}_{key}"] = val
            rec["settle_ok"] = int(ok and (settled or j > 0))
            recs.append(rec)
            prev_read = rec["t_read"]
        return recs


class _Settled:
    """A frame seen by the settle rule as one that settles (a row's run-up start)."""

    __slots__ = ("index", "repeat", "settle")

    def __init__(self, fr):
        self.index, self.repeat, self.settle = fr.index, fr.repeat, True


def first_of(frames, row):
    return frames[row.frames[0]]


def _ns_at_ew_times(enc):
    """The N/S counts interpolated to the E/W encoder's sampling times."""
    t, cn, _ce, tn = enc
    return np.interp(t, tn, cn) if len(t) > 1 else np.asarray(cn, dtype=float)


def _truth_arrays(lines) -> tuple:
    if not lines:
        return (np.empty(0), np.empty(0), np.empty(0))
    return (np.array([r.t for r in lines], float), np.array([r.x for r in lines], float),
            np.array([r.y for r in lines], float))


def _crossing(track, row, fallback: float) -> float:
    """When the track's along-scan position crossed the row start (``ew0``), interpolated;
    ``fallback`` when it does not cross it."""
    pos = (track.ew - row.ew0) * row.direction
    idx = np.nonzero((pos[:-1] < 0.0) & (pos[1:] >= 0.0))[0]
    if idx.size == 0:
        return fallback
    i = int(idx[-1])
    p0, p1 = pos[i], pos[i + 1]
    f = -p0 / (p1 - p0) if p1 != p0 else 0.0
    t = float(track.t[i] + f * (track.t[i + 1] - track.t[i]))
    return t if math.isfinite(t) else fallback
