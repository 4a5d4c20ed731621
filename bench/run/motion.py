"""One frame of a run: homing, moves, the approach, the settle rule, reading and comparing
(the engine's :class:`~bench.run.engine.Engine` is a :class:`FrameCycle`). Every wait is
:func:`~bench.run.wait.wait_for` on the rig's clock; every device call is timed."""
from __future__ import annotations

import math
import time
from typing import Any, Callable

from bench.analysis.compare import compare_frame
from bench.run import events as ev
from bench.run.state import RunState
from bench.run.wait import Standing, wait_for
from bench.model.roles import AXIS_ROLES as ROLES
from bench.scene.buscost import BusCost
from bench.scene.estimate import ARRIVAL_GUARD_S
from bench.scene.motion import approach_points
from drivers.base import axis_statuses, move_axes, read_encoders
from drivers.errors import DeviceFault, DeviceTimeout

S = RunState


class StopRequested(Exception):
    """The operator asked to stop (any door); carries the reason."""


class LostStepsAbort(Exception):
    """Encoders disagree with the commanded steps beyond the scene's threshold."""


class Scales:
    """The rig's conversions on Python floats, bit-identical to the configuration's numpy
    ones (``AxisConfig.to_angle``, ``EncoderConfig.to_angle``, ``planner.move_time``): per
    frame they run on scalars, where numpy's call overhead is most of the cost."""

    __slots__ = ("steps", "counts", "profile")

    def __init__(self, cfg):
        self.steps = [(cfg.axes[r].steps_per_rad, cfg.axes[r].home) for r in ROLES]
        self.counts = [(cfg.encoders[r].zero_counts, cfg.encoders[r].counts_per_rad) for r in ROLES]
        self.profile = [(cfg.axes[r].max_speed, cfg.axes[r].accel) for r in ROLES]

    def step_angle(self, i: int, steps) -> float:
        spr, home = self.steps[i]
        return float(steps) / spr + home

    def count_angle(self, i: int, counts) -> float:
        zero, cpr = self.counts[i]
        return (float(counts) - zero) / cpr

    def move_s(self, i: int, dsteps) -> float:
        """Trapezoidal (or triangular) move time (s) of |dsteps| steps of axis i."""
        v, a = self.profile[i]
        d = abs(float(dsteps))
        return 2.0 * math.sqrt(d / a) if d < v * v / a else d / v + v / a


class FrameCycle:
    """The motion and measurement half of the engine: the engine's state (axes, encoders,
    options, clock, control, the event bus, :class:`Scales`) is set up by
    :class:`~bench.run.engine.Engine`."""

    # set up by the engine
    scales: Scales
    scene: Any
    cfg: Any
    axes: list
    encoders: list
    truth: Any
    opt: Any
    control: Any
    bus: ev.EventBus
    _pos: tuple[int, int] | None
    _arrived: tuple[int, int]
    _baseline: tuple[float, float]
    _sign: int
    _overshoot: Any
    _enc_minus_cmd: tuple[float, float]
    _truth_at: float | None     # truth_start_at(truth, cfg): None, no paired reads
    approach_moves: int

    # provided by the engine (bench.run.engine.Engine)
    def _dev(self, fn: Callable[..., Any], *args: Any) -> Any:
        raise NotImplementedError

    def _sleep(self, dt: float) -> None:
        raise NotImplementedError

    def _now(self) -> float:
        raise NotImplementedError

    def _to(self, new: RunState) -> None:
        raise NotImplementedError

    def _event(self, kind: str, message: str) -> None:
        raise NotImplementedError

    def _publish(self, event: ev.Event) -> None:
        raise NotImplementedError

    def _check_stop(self) -> None:
        raise NotImplementedError

    def _stop_now(self) -> None:
        raise NotImplementedError


    # -- motion: every wait is wait_for on the rig's clock -------------------------------------
    def _prepare(self, homing: bool) -> None:
        for ax in self.axes:
            self._dev(ax.enable)
        sts = self._dev(axis_statuses, self.axes)
        need = [ax for ax, st in zip(self.axes, sts) if homing or not st.homed]
        if need and (self.opt.home_at_start or homing):
            self._home(need)
        else:
            self._take_baseline()
            self._to(S.RUNNING)

    def _take_baseline(self) -> None:
        """Encoder-minus-commanded angle (counts) of both axes standing after homing: the
        constant zero offsets, which lost-step detection must not mistake for lost steps."""
        sts = self._dev(axis_statuses, self.axes)
        rd = self._dev(read_encoders, self.encoders)
        self._baseline = (0.0, 0.0)
        self._pos = tuple(s.position for s in sts)
        self._arrived = (0, 0)  # homed: which side the gears rest on is not ours to know
        self._baseline = self._lost_steps(self._pos, rd)
        self._event("baseline", "encoder minus commanded at %s: %.0f (ns) / %.0f (ew) counts"
                    % (tuple(s.position for s in sts), *self._baseline))

    def _home(self, axes) -> None:
        """Home ``axes`` (homing state), wait until every one stands homed, take the baseline."""
        self._to(S.HOMING)
        for ax in axes:
            self._dev(ax.home)
        standing = Standing()

        def homed():
            sts = self._dev(axis_statuses, axes)
            self._raise_faults(axes, sts)
            if all(not s.moving and s.homed for s in sts):
                return True
            if standing.for_s(any(s.moving for s in sts), self._now()) > 4 * self.opt.arrive_timeout_s:
                ax = next(a for a, s in zip(axes, sts) if not s.homed)
                raise DeviceFault(_name(ax), "standing but not homed, with no fault reported", "home")
            return None

        def timeout():
            raise DeviceTimeout(_name(axes[0]), f"homing not done after {self.opt.move_timeout_s:g} s",
                                "home")

        # homing runs to a switch whose place the engine does not know: nothing to predict, so
        # it is polled at its own (slower) rate, each poll being bus transactions
        wait_for(homed, now=self._now, sleep=self._sleep, poll_s=self.opt.home_poll_s, start=self._now(),
                 timeout_s=self.opt.move_timeout_s, on_timeout=timeout, between=self._check_stop)
        self._take_baseline()
        self._to(S.RUNNING)

    def _raise_faults(self, axes, sts) -> None:
        for ax, st in zip(axes, sts):
            if st.fault:
                raise DeviceFault(_name(ax), f"axis reports fault {st.fault!r}", "status")

    def _predicted_end(self, targets, commanded) -> float:
        """When the last axis should stand at its target (rig clock): each axis's trapezoid
        from the moment its command was answered (``commanded``, one time per axis; the drive
        started on the request, before its answer, so this is the later bound)."""
        if self._pos is None:
            return commanded[-1]
        sc = self.scales
        moves = [sc.move_s(i, targets[i] - self._pos[i]) for i in (0, 1)]
        if not any(moves):
            return commanded[-1]
        return ARRIVAL_GUARD_S + max(t + m for t, m in zip(commanded, moves))

    def _move(self, targets: tuple[int, int]) -> float:
        """Command both axes, then wait until both stand at their targets; returns the time."""
        commanded = []
        if self._dev(move_axes, self.axes, [int(t) for t in targets]):
            commanded = [self._now()] * len(self.axes)   # one batch, taken when it returns
        else:
            for ax, tgt in zip(self.axes, targets):
                self._dev(ax.move_to, int(tgt))
                commanded.append(self._now())
        t0 = commanded[-1]
        if self.opt.predict_moves:
            # Sleep until the profile each drive runs should have ended (or predict_margin of
            # it), in slices so that Ctrl-C is prompt: a status poll is a bus transaction, and
            # polling a move we know is running only loads the bus. Arrival is still decided
            # by the polled status: a move is never assumed done.
            m = self.opt.predict_margin
            end = t0 + m * (self._predicted_end(targets, commanded) - t0) if m < 1.0 else \
                self._predicted_end(targets, commanded)
            left = end - self._now()
            while left > 0 and self.control.stop_reason is None:
                dt = min(left, 0.05)
                self._sleep(dt)
                left -= dt
        t = self._wait_arrival(targets, t0)
        self._pos = targets
        return t

    def _wait_arrival(self, targets, start: float, what: str | None = None) -> float:
        """Poll both axes' statuses until both stand at ``targets``; returns the time. A fault,
        standing off target with no fault (the drive refused or cut the move), or no arrival
        within the move timeout is a device error."""
        standing = Standing()

        def arrived():
            sts = self._dev(axis_statuses, self.axes)
            self._raise_faults(self.axes, sts)
            if all(not s.moving and s.position == t for s, t in zip(sts, targets)):
                return self._now()
            if standing.for_s(any(s.moving for s in sts), self._now()) > self.opt.arrive_timeout_s:
                ax, st, tgt = next((a, s, t) for a, s, t in zip(self.axes, sts, targets)
                                   if s.position != t)
                raise DeviceFault(_name(ax), f"stopped at {st.position} steps, not at the "
                                  f"commanded {tgt}, with no fault reported", "move_to")
            return None

        def timeout():
            raise DeviceTimeout(_name(self.axes[0]), f"{what or f'move to {targets}'} not done "
                                f"after {self.opt.move_timeout_s:g} s", "move_to")

        return wait_for(arrived, now=self._now, sleep=self._sleep, poll_s=self.opt.poll_s,
                        start=start, timeout_s=self.opt.move_timeout_s, on_timeout=timeout,
                        between=self._stop_now)

    def _approach(self, targets: tuple[int, int]) -> float:
        """Move to the targets; with a unidirectional approach, first to the overshoot point
        of each axis that would arrive from the wrong side. Returns the time of arrival."""
        if self._sign:
            known = self._pos is not None
            via, need = approach_points(
                self._pos if known else targets, targets, self._sign, self._overshoot,
                [not known or a != self._sign for a in self._arrived])
            if need.any():
                self.approach_moves += 1
                self._move((int(via[0]), int(via[1])))
        t = self._move(targets)
        if self._sign:
            self._arrived = (self._sign, self._sign)  # every axis's last move ran that way
        return t

    def _read_paired(self):
        """One read of both encoders with the truth sensor's split reading begun on its own
        line ``_truth_at`` s into it (when the E/W encoder samples: ``BusCost.truth_start_at``),
        so that both see the mirror at (nearly) one instant; returns (readings, truth)."""
        truth = self.truth
        self._dev(truth.begin_read, self._now() + self._truth_at)
        try:
            rd = self._dev(read_encoders, self.encoders)
        except BaseException:
            truth.abandon_read()
            raise
        return rd, self._dev(truth.end_read)

    def _settle(self, fr, t_moved: float, paired: list | None = None):
        """Apply the settle rule; returns (readings, samples, ok). ``paired``: the reading
        after a dwell is a paired one (:meth:`_read_paired`) where the truth sensor can split
        its reading, and the truth reading is appended to ``paired``."""
        st = self.scene.settle
        if not getattr(fr, "settle", True):
            # inside an E/W sweep row the planner asks for no settle: read on arrival
            return self._dev(read_encoders, self.encoders), [], True
        if st.kind == "dwell":
            if st.dwell_s > 0:
                self._sleep(st.dwell_s)
            if paired is not None and self._truth_at is not None:
                rd, truth = self._read_paired()
                paired.append(truth)
                return rd, [], True
            return self._dev(read_encoders, self.encoders), [], True
        if st.dwell_s > 0:
            self._sleep(st.dwell_s)
        samples: list = []
        k = max(2, self.opt.stable_samples)
        last_rd: list = []

        def stable():
            rd = self._dev(read_encoders, self.encoders)
            last_rd[:] = [rd]
            samples.append((rd[0].t, rd[0].counts, rd[1].counts))
            if len(samples) >= k:
                last = samples[-k:]
                if all(max(s[i] for s in last) - min(s[i] for s in last) <= st.counts for i in (1, 2)):
                    return rd, samples, True
            return None

        def timeout():
            self._event("settle_timeout", f"frame {fr.index} repeat {fr.repeat}: encoders not "
                        f"stable within {st.counts} counts after {st.timeout_s:g} s; frame flagged")
            return last_rd[0], samples, False

        # a sample every sample_s, start to start, however long the read takes on the bus
        return wait_for(stable, now=self._now, sleep=self._sleep, poll_s=self.opt.sample_s,
                        start=t_moved, timeout_s=st.timeout_s, on_timeout=timeout, fixed_rate=True)

    def _measure(self, fr):
        """Move to one frame, settle, read, compare: returns (frame record, settle samples,
        the judged error in µrad)."""
        targets = (int(fr.steps_ns), int(fr.steps_ew))
        for attempt in (1, 2):
            t_start = self._now()
            t_moved = self._approach(targets)
            shown = self.bus.displays  # the writers take only the compared frame
            if shown:
                self._publish(ev.FrameMoved(t_moved, fr.repeat, fr.index, targets, t_moved))
            paired: list = []
            readings, samples, ok = self._settle(fr, t_moved, paired)
            if paired:
                truth = paired[0]
            else:           # after the settle rule's last sample, which it knew last only then
                truth = self._dev(self.truth.read) if self.truth is not None else None
            t_read = self._now()
            if shown:
                self._publish(ev.FrameRead(t_read, fr.repeat, fr.index,
                                           (readings[0].counts, readings[1].counts),
                                           (truth.x, truth.y) if truth is not None else None, ok))
            lost = self._lost_steps(targets, readings)
            worst = max(abs(x) for x in lost)
            thr = self.scene.lost_steps.threshold_counts
            if worst <= thr:
                break
            off = " and ".join(r for r, x in zip(ROLES, lost) if abs(x) > thr)
            msg = (f"frame {fr.index} repeat {fr.repeat}: axis {off} off: encoders differ from "
                   f"commanded steps by {lost[0]:.0f} (ns) / {lost[1]:.0f} (ew) counts, threshold {thr}")
            self._event("lost_steps", msg)
            if self.scene.lost_steps.action == "abort" or attempt == 2:
                raise LostStepsAbort(msg + ("" if attempt == 1 else " (again after re-homing)"))
            self._event("rehome", f"re-homing both axes after lost steps at frame {fr.index}")
            self._home(self.axes)
        sc = self.scales
        cmd_beta = sc.step_angle(0, targets[0])
        cmd_alpha = sc.step_angle(1, targets[1])
        enc_beta = sc.count_angle(0, readings[0].counts)
        enc_alpha = sc.count_angle(1, readings[1].counts)
        rec = {
            "repeat": int(fr.repeat), "idx": int(fr.index), "kind": getattr(fr, "kind", "image"),
            "target_ew": float(fr.ew), "target_ns": float(fr.ns),
            "cmd_beta": cmd_beta, "cmd_alpha": cmd_alpha,
            "cmd_steps_ns": targets[0], "cmd_steps_ew": targets[1],
            "enc_counts_ns": int(readings[0].counts), "enc_counts_ew": int(readings[1].counts),
            "enc_beta": enc_beta, "enc_alpha": enc_alpha,
            "lost_steps_ns": float(lost[0]), "lost_steps_ew": float(lost[1]),
            "settle_s": float(t_read - t_moved), "settle_ok": int(ok),
            "t_start": float(t_start), "t_moved": float(t_moved), "t_read": float(t_read),
            "wall_time": time.time(),
        }
        rec.update(compare_frame(
            self.scene.mirror, target_ew=fr.ew, target_ns=fr.ns, cmd_beta=cmd_beta,
            cmd_alpha=cmd_alpha, enc_beta=enc_beta, enc_alpha=enc_alpha,
            truth=(truth.x, truth.y) if truth is not None else None, sub_lon=self.scene.sub_lon,
            mounting=getattr(self.cfg, "mounting", None), encoder_minus_commanded=self._enc_minus_cmd))
        err = rec.get("truth_err_urad", rec.get("enc_err_urad"))
        return rec, samples, err

    def _lost_steps(self, targets, readings) -> tuple[float, float]:
        """Encoder angle minus commanded angle, in encoder counts, per axis (ns, ew), less the
        baseline taken after homing."""
        sc = self.scales
        out = [(sc.count_angle(i, readings[i].counts) - sc.step_angle(i, targets[i]))
               * sc.counts[i][1] - self._baseline[i] for i in (0, 1)]
        return (out[0], out[1])


def truth_start_at(truth, cfg) -> float | None:
    """Seconds into a read of both encoders at which a paired read begins the truth sensor's
    reading (:meth:`bench.scene.buscost.BusCost.truth_start_at`), or None where the sensor
    cannot split a reading (``splits``) or the rig has none."""
    if truth is None or getattr(truth, "splits", False) is not True:
        return None
    return BusCost(cfg).truth_start_at()


def _name(dev) -> str:
    return str(getattr(dev, "name", type(dev).__name__))
