"""One axis of the plant: the stepper, its profile, backlash, resonance, encoder, home switch
and hard limits, advanced exactly to the clock's time (see :mod:`fakes.plant`)."""
from __future__ import annotations

import math
import random
from typing import Any, ContextManager, Protocol

from fakes.plant.config import BLOCKING_FAULTS, AxisConfig
from fakes.plant.profile import _Segment, _sign, trapezoid
from fakes.resonance import Resonator


class _PlantHost(Protocol):
    """What an axis takes from its plant (:class:`fakes.plant.Plant`, which imports this
    module): the lock every axis shares and the clock."""

    @property
    def lock(self) -> ContextManager[Any]: ...

    @property
    def clock(self) -> Any: ...     # a SimClock, RealClock or the caller's clock object


class AxisPlant:
    """One axis of the plant. Read the module docstring for units, faults and time."""

    def __init__(self, name: str, config: AxisConfig, plant: _PlantHost, zero_rad: float,
                 encoder_zero_rad: float, seed):
        self.name = name
        self.config = config
        self._plant = plant
        self._lock = plant.lock
        self._clock = plant.clock
        self._zero = zero_rad
        self._enc_zero = encoder_zero_rad
        self._res = Resonator(config.resonance_hz, config.damping)
        self._noise = random.Random(f"encoder:{seed}:{name}")
        self._slip = random.Random(f"slip:{seed}:{name}")
        self._t = self._clock.now()
        self._x = float(config.power_on_offset_steps)    # counter, steps
        self._v = 0.0
        self._offset = float(config.power_on_offset_steps)  # counter minus rotor, steps
        b = config.backlash_rad
        self._shaft = -0.5 * b  # as if the last motion was positive: gear in contact
        self._th = 0.0          # resonance deflection, rad
        self._om = 0.0          # and its rate, rad/s
        self._plan: list[_Segment] = []
        self._seg = 0
        self._plan_kind: str | None = None
        self._target = config.power_on_offset_steps
        self._enabled = False
        self._homed = False
        self._fault: str | None = None
        self.lost_steps = 0.0   # total steps the rotor missed (diagnostics)

    # ---- time ---------------------------------------------------------------------------
    def _advance(self) -> None:
        t_now = self._clock.now()
        spr = self.config.steps_per_rad
        half_b = 0.5 * self.config.backlash_rad
        while self._t < t_now:
            if self._seg >= len(self._plan):
                self._th, self._om = self._res.step(self._th, self._om, 0.0, t_now - self._t)
                self._t = t_now
                break
            seg = self._plan[self._seg]
            tb = min(seg.t1, t_now)
            xb = seg.x_at(tb)
            dx = xb - self._x
            lost = seg.lost_ratio * dx
            self._offset += lost
            self.lost_steps += abs(lost)
            gear = (xb - self._offset) / spr
            self._shaft = min(max(self._shaft, gear - half_b), gear + half_b)
            a_rad = seg.a * (1.0 - seg.lost_ratio) / spr
            self._th, self._om = self._res.step(self._th, self._om, a_rad, tb - self._t)
            self._x = xb
            self._v = seg.v_at(tb)
            self._t = tb
            if tb >= seg.t1:
                self._seg += 1
                if seg.event is not None:
                    self._fault = seg.event
                if self._seg >= len(self._plan):
                    self._finish_plan()

    def _finish_plan(self) -> None:
        self._v = 0.0
        if self._plan_kind == "home" and self._fault == "limit":
            # a hard limit cut the search short: the switch was never reached, nothing is homed
            self._target = int(math.floor(self._x + 0.5))
        elif self._plan_kind == "home":
            # the switch is found: the counter is zeroed and the lost steps forgotten
            self._offset -= self._x
            self._x = 0.0
            self._offset = 0.0 if abs(self._offset) < 1e-6 else self._offset
            self._homed = True
            self._target = 0
        self._plan_kind = None

    # ---- planning -----------------------------------------------------------------------
    def _segments(self, t0: float, x0: float, v0: float, phases) -> list[_Segment]:
        out = []
        t, x, v = t0, x0, v0
        for dur, a in phases:
            if dur <= 0.0:
                continue
            x1 = x + v * dur + 0.5 * a * dur * dur
            v1 = v + a * dur
            seg = _Segment(t, t + dur, x, v, a, x1)
            seg.lost_ratio = self._lost_ratio(seg, v1)
            out.append(seg)
            t, x, v = t + dur, x1, v1
        return out

    def _lost_ratio(self, seg: _Segment, v1: float) -> float:
        cfg = self.config
        vpk = max(abs(seg.v0), abs(v1))
        f_speed = max(0.0, 1.0 - cfg.pullout_speed / vpk) if vpk > 0 else 0.0
        f_acc = max(0.0, 1.0 - cfg.torque_accel / abs(seg.a)) if seg.a else 0.0
        raw = 1.0 - (1.0 - f_speed) * (1.0 - f_acc)
        dx = abs(seg.x1 - seg.x0)
        if raw <= 0.0 or dx == 0.0:
            return 0.0
        cyc = cfg.cycle_steps
        lost = math.floor(raw * dx / cyc + 0.5) * cyc
        return min(1.0, lost / dx)

    def _set_plan(self, segs: list[_Segment], target: float, kind: str) -> None:
        if segs:
            segs[-1].x1 = float(target)   # exact end point (the phases' sum drifts by ~1e-9)
        segs = self._check_hard_limit(segs)
        if kind != "home":   # a hard limit may have cut the move short
            self._target = int(math.floor((segs[-1].x1 if segs else self._x) + 0.5))
        self._plan = segs
        self._seg = 0
        self._plan_kind = kind if segs else None
        if not segs:
            self._v = 0.0
            if kind == "home":
                self._plan_kind = "home"
                self._finish_plan()

    def _check_hard_limit(self, segs: list[_Segment]) -> list[_Segment]:
        """Truncate a plan where the output crosses a hard limit; quick-stop from there."""
        cfg = self.config
        spr, lim = cfg.steps_per_rad, cfg.hard_limit_rad

        def angle(x: float) -> float:
            return (x - self._offset) / spr + self._zero

        for i, seg in enumerate(segs):
            a0, a1 = angle(seg.x0), angle(seg.x1)
            out_dir = _sign(seg.x1 - seg.x0)
            beyond = (a1 > lim and out_dir > 0) or (a1 < -lim and out_dir < 0)
            if not beyond:
                continue
            bound = lim if out_dir > 0 else -lim
            if abs(a0) >= lim and _sign(a0) == out_dir:
                tc = seg.t0
            else:
                lo, hi = seg.t0, seg.t1    # monotone segment: bisection on the crossing
                for _ in range(80):
                    mid = 0.5 * (lo + hi)
                    if (angle(seg.x_at(mid)) - bound) * out_dir < 0:
                        lo = mid
                    else:
                        hi = mid
                tc = hi
            xc, vc = seg.x_at(tc), seg.v_at(tc)
            head = segs[:i]
            if tc > seg.t0:
                cut = _Segment(seg.t0, tc, seg.x0, seg.v0, seg.a, xc, seg.lost_ratio)
                head.append(cut)
            stop = self._stop_segments(tc, xc, vc, cfg.quickstop_accel)
            if head:
                head[-1].event = "limit"
            else:
                self._fault = "limit"   # already at the limit and driving outward: trips now
            return head + stop
        return segs

    def _stop_segments(self, t: float, x: float, v: float, amax: float) -> list[_Segment]:
        """Decelerate to rest on a whole microstep, at no more than ``amax``."""
        if v == 0.0:
            return []
        s = _sign(v)
        natural = x + s * v * v / (2.0 * amax)
        target = math.ceil(natural - 1e-9) if s > 0 else math.floor(natural + 1e-9)
        dist = abs(target - x)
        a = v * v / (2.0 * dist) if dist > 0 else amax
        segs = self._segments(t, x, v, [(abs(v) / a, -s * a)])
        if segs:
            segs[-1].x1 = float(target)
        return segs

    def _halt(self) -> None:
        """Stop at once (no deceleration), snapping the counter to a whole step."""
        rotor = self._x - self._offset
        self._x = float(round(self._x))
        self._offset = self._x - rotor
        self._v = 0.0
        self._plan = []
        self._seg = 0
        self._plan_kind = None
        self._target = int(self._x)

    # ---- commands -----------------------------------------------------------------------
    def enable(self) -> None:
        """Energise the motor; clears a "disabled" fault."""
        with self._lock:
            self._advance()
            self._enabled = True
            if self._fault == "disabled":
                self._fault = None

    def disable(self) -> None:
        """De-energise the motor: a moving axis stops where it is."""
        with self._lock:
            self._advance()
            if self._plan:
                self._halt()
            self._enabled = False

    def _may_move(self) -> bool:
        if not self._enabled:
            self._fault = "disabled"
            return False
        return self._fault not in BLOCKING_FAULTS

    def _check_speeds(self) -> None:
        cfg = self.config
        for name in ("max_speed", "accel", "home_speed"):
            value = getattr(cfg, name)
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"plant axis {self.name}: config.{name} must be > 0, got {value!r}")

    def move_to(self, steps: int, speed: float | None = None, accel: float | None = None) -> bool:
        """Start a move to the absolute counter position ``steps``; False if refused (see fault).

        ``speed``: the move's cruise speed, steps/s (> 0; None: ``config.max_speed``), at
        ``accel`` (steps/s², None: ``config.accel``). Sent while moving, the trapezoid starts from the current position
        and velocity (re-targeting: no stop in between). The device checks its own bounds on
        the speed; the plant only refuses one that is not a finite positive number."""
        for what, value in (("speed", speed), ("accel", accel)):
            if value is not None and not (value > 0 and math.isfinite(value)):
                raise ValueError(f"plant axis {self.name}: move {what} must be > 0, got {value!r}")
        with self._lock:
            self._advance()
            if not self._may_move():
                return False
            steps = int(steps)
            cfg = self.config
            assert cfg.soft_min_steps is not None and cfg.soft_max_steps is not None  # __post_init__
            if not cfg.soft_min_steps <= steps <= cfg.soft_max_steps:
                self._fault = "soft_limit"
                return False
            self._check_speeds()
            if self._fault == "soft_limit":
                self._fault = None
            vmax = cfg.max_speed if speed is None else float(speed)
            phases = trapezoid(self._x, self._v, steps, vmax, cfg.accel if accel is None else float(accel))
            self._target = steps
            self._set_plan(self._segments(self._t, self._x, self._v, phases), steps, "move")
            return True

    def stop(self) -> None:
        """Decelerate to rest at ``config.accel``, ending on a whole microstep."""
        with self._lock:
            self._advance()
            if not self._plan:
                return
            segs = self._stop_segments(self._t, self._x, self._v, self.config.accel)
            if not segs:
                self._halt()
                return
            self._target = int(segs[-1].x1)
            self._plan, self._seg, self._plan_kind = segs, 0, "stop"

    def home(self) -> bool:
        """Seek the home switch (final approach positive, slow); then position 0 and homed."""
        with self._lock:
            self._advance()
            if not self._may_move():
                return False
            cfg = self.config
            self._check_speeds()
            switch = self._offset           # counter value where the rotor is at the switch
            start = switch - cfg.home_approach_steps
            segs: list[_Segment] = []
            x, v, t = self._x, self._v, self._t
            if x > start or v != 0.0:
                segs = self._segments(t, x, v, trapezoid(x, v, start, cfg.max_speed, cfg.accel))
                if segs:
                    segs[-1].x1 = start
                    t, x, v = segs[-1].t1, start, 0.0
            if self._fault == "soft_limit":
                self._fault = None
            tail = self._segments(t, x, v, trapezoid(x, v, switch, cfg.home_speed, cfg.accel))
            self._homed = False
            self._target = 0
            self._set_plan(segs + tail, switch, "home")
            return True

    def clear_fault(self) -> None:
        """Acknowledge a latched fault so the axis accepts moves again."""
        with self._lock:
            self._advance()
            self._fault = None

    def inject_stall(self) -> None:
        """The rotor stalls: the axis stops at once, loses 1-8 electrical cycles, fault "stall"."""
        with self._lock:
            self._advance()
            s = _sign(self._v) or self._slip.choice((-1.0, 1.0))
            lost = self._slip.randint(1, 8) * self.config.cycle_steps
            self._halt()
            self._offset += s * lost   # the counter is ahead of the rotor
            self.lost_steps += lost
            self._fault = "stall"

    # ---- state --------------------------------------------------------------------------
    @property
    def clock(self):
        return self._clock

    @property
    def enabled(self) -> bool:
        with self._lock:
            return self._enabled

    @property
    def position(self) -> int:
        """Commanded (counter) position now, microsteps."""
        with self._lock:
            self._advance()
            return int(math.floor(self._x + 0.5))

    @property
    def target(self) -> int:
        with self._lock:
            self._advance()
            return int(self._target)

    @property
    def moving(self) -> bool:
        with self._lock:
            self._advance()
            return self._seg < len(self._plan)

    @property
    def velocity(self) -> float:
        """Commanded velocity now, steps/s."""
        with self._lock:
            self._advance()
            return self._v if self._seg < len(self._plan) else 0.0

    @property
    def homed(self) -> bool:
        with self._lock:
            self._advance()
            return self._homed

    @property
    def fault(self) -> str | None:
        with self._lock:
            self._advance()
            return self._fault

    def rotor_steps(self) -> float:
        """Where the rotor really is, in counter-free steps from the home switch."""
        with self._lock:
            self._advance()
            return self._x - self._offset

    def resonance(self) -> tuple[float, float]:
        """Mirror deflection (rad) and its rate (rad/s) relative to the shaft, now."""
        with self._lock:
            self._advance()
            return self._th, self._om

    def angle(self) -> float:
        """True mechanical angle of the mirror now (rad): zero error, backlash, slip, resonance."""
        with self._lock:
            self._advance()
            return self._zero + self._shaft + self._th

    def encoder_angle(self) -> float:
        """Noise-free angle the encoder would report (rad), including its hidden zero offset."""
        with self._lock:
            return self.angle() + self._enc_zero

    def encoder_counts(self) -> int:
        """Absolute encoder value (counts), signed in [-N/2, N/2): resolution, offset and noise."""
        with self._lock:
            cfg = self.config
            raw = self.encoder_angle() * cfg.encoder_counts_per_rad
            if cfg.encoder_noise_counts:
                raw += self._noise.gauss(0.0, cfg.encoder_noise_counts)
            n = cfg.encoder_counts_per_rev
            return (int(math.floor(raw + 0.5)) + n // 2) % n - n // 2
