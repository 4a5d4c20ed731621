"""Motion as the planner, its estimate and the engine see it: the rest-to-rest trapezoid of a
move (``max_speed_steps_s``, ``accel_steps_s2``), a move from any state (:class:`Profile`: a
sweep's E/W rows and turnarounds) and, with a unidirectional approach (``[scan] approach``),
the overshoot point an axis stops at first so that its last move into the target runs in the
approach's direction."""
from __future__ import annotations

import math

import numpy as np

from bench.scene.config import RigConfig, Scene

APPROACH_SIGN = {"direct": 0, "positive": 1, "negative": -1}


def move_time(dsteps, max_speed: float, accel: float):
    """Trapezoidal (or triangular) move time (s) for |dsteps| steps; array in, array out."""
    d = np.abs(np.asarray(dsteps, dtype=float))
    d_ramp = max_speed * max_speed / accel  # distance spent accelerating + decelerating
    tri = 2.0 * np.sqrt(d / accel)
    trap = d / max_speed + max_speed / accel
    return np.where(d < d_ramp, tri, trap)


def move_phases(dsteps: float, max_speed: float, accel: float) -> list[tuple[float, float]]:
    """The rest-to-rest profile of a move of ``dsteps`` steps as (duration s, acceleration
    steps/s^2) phases: accelerate, cruise (if the ramps leave room), decelerate."""
    d = abs(float(dsteps))
    if d == 0.0:
        return []
    s = 1.0 if dsteps > 0 else -1.0
    if d >= max_speed * max_speed / accel:
        ramp = max_speed / accel
        return [(ramp, s * accel), ((d - max_speed * max_speed / accel) / max_speed, 0.0),
                (ramp, -s * accel)]
    half = math.sqrt(d / accel)
    return [(half, s * accel), (half, -s * accel)]


def overshoot_steps(scene: Scene, rig: RigConfig) -> tuple[int, int]:
    """The scene's approach overshoot in whole motor steps per axis (ns, ew), at least one."""
    ov = getattr(scene, "approach_overshoot", 0.0)
    return tuple(max(1, math.ceil(ov * rig.axes[r].steps_per_rad - 1e-9)) for r in ("ns", "ew"))


def approach_points(prev, target, sign: int, overshoot, unknown=None):
    """Where each axis stops before its target so that the last move into it runs in direction
    ``sign`` (+1 / -1; 0: direct): ``target - sign * overshoot`` where the move runs against
    ``sign`` (or is no move while ``unknown`` says the axis's arrival side is not known),
    else the target. Steps, arrays (..., 2) ns/ew; returns (via, need) with need bool."""
    prev, target = np.asarray(prev), np.asarray(target)
    if not sign:
        return target, np.zeros(target.shape, dtype=bool)
    d = target - prev
    need = d * sign < 0
    if unknown is not None:
        need |= (d == 0) & np.asarray(unknown, dtype=bool)
    return np.where(need, target - sign * np.asarray(overshoot), target), need


class Profile:
    """An axis's motion from a known state: constant-acceleration phases from ``(t0, x0, v0)``
    to rest at a target, as a drive runs a move at a set speed (re-targeted from any velocity:
    a move against the velocity first decelerates to rest). Steps, s."""

    def __init__(self, t0: float, x0: float, v0: float, target: float, vmax: float, accel: float):
        self.t0, self.x0, self.v0 = float(t0), float(x0), float(v0)
        phases: list[tuple[float, float]] = []
        x, v, a = float(x0), float(v0), float(accel)
        d = target - x
        if v != 0.0:
            sv = 1.0 if v > 0 else -1.0
            stop = v * v / (2.0 * a)
            if (d > 0) != (sv > 0) or abs(d) < stop * (1.0 - 1e-12):
                phases.append((abs(v) / a, -sv * a))
                x += sv * stop
                v = 0.0
                d = target - x
        if d != 0.0:
            sd = 1.0 if d > 0 else -1.0
            u0 = max(0.0, sd * v)
            dist = abs(d)
            if u0 > vmax:                     # too fast: down to vmax, cruise, ramp down
                d1 = (u0 * u0 - vmax * vmax) / (2.0 * a)
                phases += [((u0 - vmax) / a, -sd * a),
                           (max(0.0, dist - d1 - vmax * vmax / (2 * a)) / vmax, 0.0),
                           (vmax / a, -sd * a)]
            elif (vmax * vmax - u0 * u0) / (2 * a) + vmax * vmax / (2 * a) <= dist:
                d_acc = (vmax * vmax - u0 * u0) / (2 * a)
                phases += [((vmax - u0) / a, sd * a),
                           ((dist - d_acc - vmax * vmax / (2 * a)) / vmax, 0.0),
                           (vmax / a, -sd * a)]
            else:
                vp = math.sqrt(a * dist + 0.5 * u0 * u0)
                phases += [((vp - u0) / a, sd * a), (vp / a, -sd * a)]
        self.phases = [(dur, acc) for dur, acc in phases if dur > 0.0]
        self.duration = sum(p[0] for p in self.phases)

    def state_at(self, t: float) -> tuple[float, float]:
        """(position, velocity) at clock time ``t``."""
        tau = t - self.t0
        x, v = self.x0, self.v0
        if tau <= 0.0:
            return x, v
        for dur, acc in self.phases:
            h = min(tau, dur)
            x += v * h + 0.5 * acc * h * h
            v += acc * h
            tau -= h
            if tau <= 0.0:
                return x, v
        return x, 0.0

    def x_at(self, t: float) -> float:
        return self.state_at(t)[0]

    def time_at(self, x_cross: float) -> float | None:
        """The first clock time the axis passes ``x_cross`` (None: it never does)."""
        t, x, v = self.t0, self.x0, self.v0
        for dur, acc in self.phases:
            x1 = x + v * dur + 0.5 * acc * dur * dur
            if (x - x_cross) * (x1 - x_cross) <= 0.0 and x1 != x:
                if acc == 0.0:
                    h = (x_cross - x) / v
                else:                          # x + v h + a h^2 / 2 = x_cross, 0 <= h <= dur
                    disc = max(0.0, v * v + 2.0 * acc * (x_cross - x))
                    roots = [(-v + sgn * math.sqrt(disc)) / acc for sgn in (1.0, -1.0)]
                    ok = [r for r in roots if -1e-12 <= r <= dur + 1e-12]
                    if not ok:
                        h = None
                    else:
                        h = min(ok)
                if h is not None:
                    return t + max(0.0, h)
            t, x, v = t + dur, x1, v + acc * dur
        return None
