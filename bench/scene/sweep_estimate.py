"""The duration estimate of a continuous sweep (``[scan] pattern = "sweep"``): the engine's
timeline (:mod:`bench.run.flyscan`) over the rows of :func:`bench.scene.sweep.plan_rows`,
with the step-stare model (:mod:`bench.scene.estimate`) for the parts that stand."""
from __future__ import annotations

from dataclasses import dataclass

from bench.scene.sweep import Profile, Row, flying_hold, reverses_into, schedule, turnaround


@dataclass(frozen=True)
class _Pose:
    """A pose the estimate's step-stare model visits (bench.scene.estimate takes frames)."""

    steps_ns: int
    steps_ew: int
    settle: bool
    ew: float = 0.0
    ns: float = 0.0
    kind: str = "image"


def row_loop_s(row: Row, lead: float | None = None) -> float:
    """From the E/W command to the sample loop's end: the last window's close, where the
    loop takes one read between its ticks (:mod:`bench.run.flyscan`); ``lead``: command to
    row start."""
    return (row.lead_s if lead is None else lead) + max(w[1] for w in row.windows)


def estimate_sweep(plan, rows: list[Row], pace):
    """The sweep's duration estimate as an :class:`bench.scene.estimate.Estimate`, on the
    engine's timeline (:mod:`bench.run.flyscan`). A row entered standing: the step-stare
    model (:func:`bench.scene.estimate.estimate` over the poses visited: the same slews,
    settles and mirror ringing) takes the axes to its run-up start and settles them; then
    the E/W command and the sample loop, to the last window's close. A row entered
    by reversing from the last one's run-down (:func:`reverses_into`): the wait for that
    run-down's end, the command, the loop. After a row: the standing turnaround (again the
    step-stare model, from where the loop ended), or nothing (the next reverses into it), or
    the run-down's end and a poll (the last row)."""
    import dataclasses

    from bench.scene.buscost import BusCost
    from bench.scene.estimate import _legs_time, estimate
    from bench.scene.motion import move_time

    scene, rig = plan.scene, plan.rig
    period = 1.0 / float(scene.sample_hz)
    cost = BusCost(rig)
    enc_s = cost.encoder_read()
    t_truth = cost.truth_read(0.0, 0.0) if rig.truth is not None else 0.0
    items = schedule(plan, rows)
    seq: list = []
    minus = plus = plus_bus = 0.0
    prev: Row | None = None
    free_after_cut = 0.0      # from the last row's loop end to its run-down's end
    prev_cut_alpha = 0.0      # where the last row's loop ended (E/W steps)
    ax_ns = rig.axes["ns"]
    hold = flying_hold(scene.settle, pace.stable_samples, period)

    def leg_into(b: _Pose) -> float:
        """What the step-stare model counts for its move into ``b`` (and the read there)."""
        a = seq[-1] if seq else _Pose(0, 0, True)
        leg = (b.steps_ns - a.steps_ns, b.steps_ew - a.steps_ew)
        end = (b.steps_ns, b.steps_ew)
        t_seen, _ = _legs_time([leg], rig, None, pace, [(cost.move_commands(end),
                                                         cost.status_poll(end), cost.move_starts(end))])
        return t_seen + enc_s + t_truth

    for n, (kind, item) in enumerate(items):
        if kind == "frame":
            seq.append(item)
            prev = None
            continue
        row = item
        assert isinstance(row, Row)
        flying = prev is not None and reverses_into(prev, row)
        start_ew = prev.end_ew if flying and prev is not None else row.start[1]
        prof = Profile(0.0, start_ew, 0.0, row.end_ew, row.speed, row.accel)
        t0 = prof.time_at(row.alpha0)
        lead = t0 if t0 is not None else row.lead_s
        loop = row_loop_s(row, lead)
        cmd_ew = cost.move_commands(row.start)[-1]
        nxt = items[n + 1][1] if n + 1 < len(items) and items[n + 1][0] == "row" else None
        nxt_flying = isinstance(nxt, Row) and reverses_into(row, nxt)
        if flying and prev is not None:
            b_prev = prev.beta_at_alpha(prev_cut_alpha)
            t_go, _b0, _t = turnaround(prev, row, b_prev, 0.0, free_after_cut, row.speed,
                                       lambda i, d: float(move_time(d, ax_ns.max_speed, ax_ns.accel)),
                                       hold, period)
            plus += t_go
        else:
            seq.append(_Pose(row.start[0], row.start[1], True, row.ew0, row.ns))
            minus += t_truth            # the stream starts there: no truth reading
        plus += cmd_ew + loop
        plus_bus += cmd_ew
        if nxt_flying:
            plus += cost.move_commands(row.start)[0]          # the N/S step's command
        elif nxt is not None:           # standing turnaround from where the loop ended
            t = loop - lead
            a_cut = prof.x_at(t0 + t if t0 is not None else loop)
            b = _Pose(int(round(row.beta_at_alpha(a_cut))), int(round(a_cut)), False, row.ew1, row.ns)
            minus += leg_into(b)
            seq.append(b)
            plus += enc_s
            plus_bus += enc_s
        else:                           # the last of a run of rows: its run-down's end
            b = _Pose(int(round(row.path_beta[-1] if row.streams_ns else row.start[0])),
                      int(row.end_ew), False, row.ew1, row.ns)
            minus += leg_into(b)
            seq.append(b)
            poll = cost.status_poll((b.steps_ns, b.steps_ew))
            plus += max(0.0, prof.duration - loop) + poll + enc_s
            plus_bus += poll + enc_s
        free_after_cut = max(0.0, prof.duration - loop)
        prev_cut_alpha = prof.x_at(loop)
        prev = row
    base = estimate(seq, dataclasses.replace(scene, pattern="serpentine"), rig, pace)
    motion = base.slew_s - minus + plus - plus_bus
    return dataclasses.replace(base, slew_s=float(motion), bus_s=float(base.bus_s + plus_bus),
                               overhead_s=len(plan.frames) * rig.frame_overhead_s)
