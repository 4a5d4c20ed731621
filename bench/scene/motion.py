"""Motion as the planner, its estimate and the engine see it: the rest-to-rest trapezoid of a
move (``max_speed_steps_s``, ``accel_steps_s2``) and, with a unidirectional approach
(``[scan] approach``), the overshoot point an axis stops at first so that its last move into
the target runs in the approach's direction."""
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
