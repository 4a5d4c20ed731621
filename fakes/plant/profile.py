"""Motion profiles of a plant axis: constant-acceleration segments and the trapezoid that takes
an axis from any position and velocity to rest at a target (see :mod:`fakes.plant`)."""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class _Segment:
    """Constant-acceleration piece of a profile, counter coordinates (steps), absolute time."""

    t0: float
    t1: float
    x0: float
    v0: float
    a: float
    x1: float = 0.0
    lost_ratio: float = 0.0     # fraction of this segment's commanded steps the rotor misses
    event: str | None = None    # fault raised when the segment ends ("limit")

    def x_at(self, t: float) -> float:
        if t >= self.t1:
            return self.x1
        tau = t - self.t0
        return self.x0 + self.v0 * tau + 0.5 * self.a * tau * tau

    def v_at(self, t: float) -> float:
        tau = min(t, self.t1) - self.t0
        return self.v0 + self.a * tau


def _sign(x: float) -> float:
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


def trapezoid(x0: float, v0: float, xt: float, vmax: float, amax: float) -> list[tuple[float, float]]:
    """Phases (duration s, acceleration steps/s²) taking (x0, v0) to rest at ``xt``.

    Re-targeting works from any velocity: a move away from the target, or one too fast to stop
    in time, first decelerates to rest; every phase keeps the velocity's sign (monotone).
    """
    phases: list[tuple[float, float]] = []
    dist = xt - x0
    if v0 != 0.0:
        sv = _sign(v0)
        stop_d = v0 * v0 / (2.0 * amax)
        if _sign(dist) != sv or abs(dist) < stop_d * (1.0 - 1e-12):
            phases.append((abs(v0) / amax, -sv * amax))
            x0 += sv * stop_d
            v0 = 0.0
            dist = xt - x0
    if dist == 0.0:
        return phases
    s = _sign(dist)
    d = abs(dist)
    u0 = max(0.0, s * v0)
    if u0 > vmax:
        d1 = (u0 * u0 - vmax * vmax) / (2.0 * amax)
        d_dec = vmax * vmax / (2.0 * amax)
        cruise = max(0.0, d - d1 - d_dec)
        phases.append(((u0 - vmax) / amax, -s * amax))
        phases.append((cruise / vmax, 0.0))
        phases.append((vmax / amax, -s * amax))
        return phases
    d_acc = (vmax * vmax - u0 * u0) / (2.0 * amax)
    d_dec = vmax * vmax / (2.0 * amax)
    if d_acc + d_dec <= d:
        phases.append(((vmax - u0) / amax, s * amax))
        phases.append(((d - d_acc - d_dec) / vmax, 0.0))
        phases.append((vmax / amax, -s * amax))
    else:
        vp = math.sqrt(amax * d + 0.5 * u0 * u0)
        phases.append(((vp - u0) / amax, s * amax))
        phases.append((vp / amax, -s * amax))
    return phases
