"""The planner: a scene and a rig -> an ordered list of frames with mechanical targets.

Frames are laid on a grid in optical angles (ew, ns); each frame's true footprint (the
detector rectangle forward-modelled through the mirror at the frame's pose) is computed,
frames that do not touch the region are left out, and the union of the rest is checked to
cover the region; if it does not, the grid step shrinks and the plan is made again.
Frames are visited in serpentine rows (north to south, alternate E/W direction), mechanical
angles come from the model's inverse on the branch nearest the previous frame.
With a unidirectional approach (``[scan] approach``) an axis whose move would arrive from the
wrong side stops ``approach_overshoot`` beyond its target first: the duration estimate counts
those legs and the soft-limit check covers every frame's overshoot point.

Duration estimate (step-stare), frame by frame as the engine runs it on the rig's clock
(``Pacing``: the ``EngineOptions`` fields that set the pace):

* move: each leg (the overshoot leg, then the target) is a rest-to-rest trapezoid per axis
  (``max_speed_steps_s``, ``accel_steps_s2``), both axes commanded together; the engine
  sleeps ``predict_margin`` of the slower profile T, then polls every ``poll_s``, so it sees
  the leg done at ``m T + poll_s * ceil((1 - m) T / poll_s)`` (m = 0 without prediction);
* settle, ``kind = "dwell"``: ``dwell_s``;
* settle, ``kind = "encoder"``: the expected first-passage time of the engine's rule
  (after ``dwell_s``, a sample every ``sample_s``; settled at ``stable_samples`` consecutive
  samples of both axes within ``counts``; given up at the first sample at or after
  ``timeout_s``) on the modelled encoder signal: the mirror resonance of each axis
  (``resonance_hz``, ``damping_ratio``) driven by the shaft's acceleration through every
  planned leg and carried over from frame to frame, starting from the ring the homing leaves
  (its final approach: ``home_approach_steps`` at ``home_speed_steps_s``, seen done at a poll
  up to ``poll_s`` later), in encoder counts (``counts_per_rev``), plus Gaussian reading
  noise (``noise_counts`` RMS) rounded to whole counts. The noise decides on which sample a
  window first fits, which shifts the ringing's phase at the next frame: the model runs
  ``SETTLE_PATHS`` noise realisations through the whole plan (a fixed draw: the estimate is
  reproducible) and takes their mean; their spread is ``settle_sd_s``, what one run may
  differ by (and a ``timeout_s`` on the sample grid is a float tie in the engine, which may
  take one sample more per timed-out frame). A rig's ``settle_estimate_s``, when given,
  overrides the model with that time per encoder settle (clamped to [dwell_s, timeout_s]);
* overhead: ``frame_overhead_s`` per frame, the rig clock spent in driver transactions
  (default 0 on a simulated clock, which does not move while a driver talks to an emulator;
  5 ms on a real one, a guess until the rig says).

Sweep plans (``pattern = "sweep"``) count cruise time between the frames of a row, but the
engine steps a sweep frame to frame: that estimate is not yet reliable (``SWEEP_NOTE``).
"""
from __future__ import annotations

import functools
import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import shapely

from bench.scene import coverage as cov
from bench.scene.config import MAX_FRAMES, RigConfig, Scene, check_lost_step_threshold, frames_along
from bench.errors import InputError, UnreachableError

_DEG = math.pi / 180.0
SHRINK = 0.96          # grid step factor per coverage iteration
MAX_ITERATIONS = 25
UNCOVERED_TOL = 1e-9   # uncovered area allowed, as a fraction of the region's area


@dataclass(frozen=True, slots=True)
class Frame:
    """One planned frame: targets (rad), mechanical angles (rad) and absolute steps."""

    index: int
    ew: float
    ns: float
    beta: float
    alpha: float
    steps_ns: int
    steps_ew: int
    repeat: int
    kind: str              # "image" | "space"
    row: int = 0           # row of the grid (0 = northmost); -1 for space looks
    settle: bool = True    # apply the settle rule (sweep mode: only at the start of a row)
    rotation: float = 0.0  # image rotation delta at this pose (rad)


@dataclass(frozen=True)
class Coverage:
    """Result of the coverage check: areas in rad^2 of (ew, ns) space."""

    region_area: float
    uncovered_area: float
    tolerance: float
    iterations: int
    step_ew: float
    step_ns: float

    @property
    def complete(self) -> bool:
        """True when what is left uncovered is within the tolerance."""
        return self.uncovered_area <= self.tolerance


@dataclass
class Plan:
    """An ordered plan. ``left_out`` counts candidate frames dropped, ``left_out_why`` by reason."""

    scene: Scene
    rig_name: str
    frames: list
    candidates: int
    left_out: int
    left_out_why: dict
    coverage: Coverage | None
    region: object = None                       # shapely geometry of the region, (ew, ns) rad
    footprints: list = field(default_factory=list)  # shapely polygon per frame (same order)
    mounting: object = None                     # the rig's 3x3 mounting (None: the default)
    rig: RigConfig | None = None                # the rig planned on (its dynamics time the plan)
    pacing: object = None                       # Pacing of the estimate (None: the engine's)

    @functools.cached_property
    def estimate(self) -> "Estimate":
        """The duration estimate (module docstring), worked out when first asked for: a run
        needs the frames, not the estimate, and the encoder-settle model costs ms a frame."""
        return _timing(self.frames, self.scene, self.rig, self.pacing or Pacing.of())

    slew_s = property(lambda self: self.estimate.slew_s, doc="moves, as the engine sees them (s)")
    settle_s = property(lambda self: self.estimate.settle_s, doc="expected settles (s)")
    settle_sd_s = property(lambda self: self.estimate.settle_sd_s,
                           doc="spread (1 sd) of the settle total over encoder noise (s)")
    settle_range_s = property(lambda self: self.estimate.settle_range_s,
                              doc="least and greatest settle total over the realisations (s)")
    settle_timeouts = property(lambda self: self.estimate.settle_timeouts,
                               doc="frames expected to time out the settle rule")
    overhead_s = property(lambda self: self.estimate.overhead_s, doc="per-frame overhead (s)")
    approach_moves = property(lambda self: self.estimate.approach_moves,
                              doc="frames with an overshoot leg, as planned")

    @property
    def estimated_duration_s(self) -> float:
        """Slews + settles + per-frame overhead (s): the expected scan time."""
        return self.slew_s + self.settle_s + self.overhead_s

    @property
    def estimate_note(self) -> str | None:
        """Why the estimate may not hold (None: it is the module docstring's model)."""
        return SWEEP_NOTE if self.scene.pattern == "sweep" else None

    def check_limits(self, rig_cfg: RigConfig) -> None:
        """Raise InputError naming the first frame whose mechanical target (or, with a
        unidirectional approach, its overshoot point) is beyond a soft limit."""
        if not self.frames:
            return
        sign = APPROACH_SIGN[getattr(self.scene, "approach", "direct")]
        over = overshoot_steps(self.scene, rig_cfg) if sign else (0, 0)

        def check(fr, axis: str, ang: float, how: str, why: str = "") -> None:
            # one message for a target and for an overshoot point ("needs ... at" / "overshoots ... to")
            lo, hi = rig_cfg.axes[axis].soft_limits
            if not lo <= ang <= hi:
                name = "beta" if axis == "ns" else "alpha"
                raise InputError(
                    f"frame {fr.index} (target ew {math.degrees(fr.ew):.4f} deg, ns "
                    f"{math.degrees(fr.ns):.4f} deg){how} the {axis} axis "
                    f"{'to' if why else 'at'} "
                    f"{name} = {math.degrees(ang):.4f} deg{why}, beyond its soft "
                    f"limits [{math.degrees(lo):g}, {math.degrees(hi):g}] deg",
                    f"{rig_cfg.path}:axes.{axis}.soft_limits_deg")

        for fr in self.frames:
            check(fr, "ns", fr.beta, " needs")
            check(fr, "ew", fr.alpha, " needs")
            if not sign:
                continue
            # any frame may be reached against the approach (after a resume or a re-homing),
            # so every frame's overshoot point must be reachable, not only the planned ones
            why = (f" ({self.scene.path}:scan.approach_overshoot_deg = "
                   f"{math.degrees(self.scene.approach_overshoot):g})")
            for k, (axis, steps) in enumerate((("ns", fr.steps_ns), ("ew", fr.steps_ew))):
                ang = float(rig_cfg.axes[axis].to_angle(steps - sign * over[k]))
                check(fr, axis, ang, f": its {self.scene.approach} approach overshoots", why)

    def to_dict(self) -> dict:
        """A JSON-ready summary (degrees and seconds)."""
        d = math.degrees
        c = self.coverage
        return {
            "scene": self.scene.name,
            "scene_path": self.scene.path,
            "rig": self.rig_name,
            "mirror": self.scene.mirror_mode,
            "region": self.scene.region.kind,
            "pattern": self.scene.pattern,
            "repeats": self.scene.repeats,
            "frames": len(self.frames),
            "image_frames": sum(f.kind == "image" for f in self.frames),
            "space_frames": sum(f.kind == "space" for f in self.frames),
            "candidates": self.candidates,
            "left_out": self.left_out,
            "left_out_why": dict(self.left_out_why),
            "coverage": None if c is None else {
                "complete": c.complete, "region_area_deg2": c.region_area / _DEG ** 2,
                "uncovered_area_deg2": c.uncovered_area / _DEG ** 2,
                "iterations": c.iterations, "step_ew_deg": d(c.step_ew), "step_ns_deg": d(c.step_ns)},
            "estimated_duration_s": self.estimated_duration_s,
            "slew_s": self.slew_s, "settle_s": self.settle_s, "overhead_s": self.overhead_s,
            "settle_sd_s": self.settle_sd_s, "settle_range_s": list(self.settle_range_s),
            "settle_timeouts": self.settle_timeouts,
            "estimate_note": self.estimate_note,
            "approach": getattr(self.scene, "approach", "direct"),
            "approach_moves": self.approach_moves,
            "frame_list": [
                {"index": f.index, "repeat": f.repeat, "kind": f.kind, "row": f.row,
                 "ew_deg": d(f.ew), "ns_deg": d(f.ns), "beta_deg": d(f.beta),
                 "alpha_deg": d(f.alpha), "steps_ns": f.steps_ns, "steps_ew": f.steps_ew,
                 "rotation_deg": d(f.rotation), "settle": f.settle}
                for f in self.frames],
        }


# --------------------------------------------------------------------------- timing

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


@dataclass(frozen=True)
class Pacing:
    """How the engine paces a frame on the rig's clock (the fields of ``EngineOptions`` the
    estimate needs): status polls every ``poll_s`` after sleeping ``predict_margin`` of the
    predicted profile (if ``predict_moves``); encoder samples every ``sample_s``, settled at
    ``stable_samples`` consecutive samples within the rule's counts."""

    poll_s: float = 0.002
    predict_moves: bool = True
    predict_margin: float = 0.9
    sample_s: float = 0.002
    stable_samples: int = 3

    @classmethod
    def of(cls, options=None) -> "Pacing":
        """The pacing of ``options`` (an ``EngineOptions``; None: the engine's defaults, which
        are this class's: tests/bench/test_estimate.py keeps the two equal)."""
        if options is None:
            return cls()
        return cls(options.poll_s, options.predict_moves, options.predict_margin,
                   options.sample_s, options.stable_samples)

    def arrival(self, t_move: float) -> float:
        """When the engine sees a move of ``t_move`` s done: the first status poll at or
        after the profile's end (polls start after the predicted sleep)."""
        if t_move <= 0.0:
            return 0.0
        t0 = self.predict_margin * t_move if self.predict_moves else 0.0
        return t0 + self.poll_s * max(0.0, math.ceil((t_move - t0) / self.poll_s - 1e-9))


class _Resonance:
    """The mirror resonance of one axis (rig keys ``resonance_hz``, ``damping_ratio``) in
    ``paths`` realisations at once: deflection theta'' + 2 zeta w theta' + w^2 theta = -a(t),
    ``a`` the shaft's angular acceleration (motor steps/s^2 over steps per rad), solved in
    closed form for piecewise constant ``a`` (the phases of a trapezoidal profile)."""

    def __init__(self, axis, encoder, paths: int):
        self.w = 2.0 * math.pi * axis.resonance_hz
        self.sigma = axis.damping_ratio * self.w
        self.wd = self.w * math.sqrt(1.0 - axis.damping_ratio ** 2)
        self.steps_per_rad = axis.steps_per_rad
        self.counts_per_rad = encoder.counts_per_rad
        self.noise = encoder.noise_counts
        self.th = np.zeros(paths)   # deflection, rad (at rest after homing)
        self.om = np.zeros(paths)   # its rate, rad/s

    def run(self, accel_steps: float, h) -> None:
        """Advance by ``h`` s (scalar, or one per path) at a constant motor acceleration."""
        h = np.asarray(h, dtype=float)
        if not np.any(h > 0.0):
            return
        eq = -accel_steps / self.steps_per_rad / (self.w * self.w)
        x0, v0 = self.th - eq, self.om
        e, c, s = np.exp(-self.sigma * h), np.cos(self.wd * h), np.sin(self.wd * h)
        self.th = eq + e * (x0 * c + (v0 + self.sigma * x0) / self.wd * s)
        self.om = e * (v0 * c - (self.w * self.w * x0 + self.sigma * v0) / self.wd * s)

    def counts(self, t, rng):
        """Encoder readings (counts, relative to the standing shaft) at times ``t`` (s, a row)
        of free decay from now, one row per path: deflection + Gaussian noise of the rig's
        ``noise_counts`` RMS, rounded to whole counts from a random sub-count offset."""
        t = np.asarray(t, dtype=float)[None, :]
        x0, v0 = self.th[:, None], self.om[:, None]
        c = self.counts_per_rad * np.exp(-self.sigma * t) * (
            x0 * np.cos(self.wd * t) + (v0 + self.sigma * x0) / self.wd * np.sin(self.wd * t))
        c = c + rng.uniform(0.0, 1.0, (c.shape[0], 1))
        if self.noise:
            c = c + rng.normal(0.0, self.noise, c.shape)
        return np.floor(c + 0.5)


def _legs_time(legs, rig: RigConfig, res, pace: Pacing) -> float:
    """Run the move legs (each a (d_ns, d_ew) in steps) through the resonators; returns the
    time until the engine sees the last leg done."""
    seen = 0.0
    for leg in legs:
        phases = [move_phases(d, rig.axes[r].max_speed, rig.axes[r].accel)
                  for r, d in zip(("ns", "ew"), leg)]
        t_seen = pace.arrival(max(sum(p[0] for p in ph) for ph in phases))
        if res is not None:
            for ph, r in zip(phases, res):
                for dur, a in ph:
                    r.run(a, dur)
                r.run(0.0, t_seen - sum(p[0] for p in ph))
        seen += t_seen
    return seen


def _encoder_settle(res, settle, pace: Pacing, rng):
    """Per path: time (s) from arrival until the encoder rule is met or times out, and
    whether it was met. Samples as the engine takes them: after ``dwell_s``, every
    ``sample_s``; settled at ``stable_samples`` (at least 2) consecutive samples of both
    axes within ``counts``; given up at the first sample at or after ``timeout_s``."""
    k = max(2, pace.stable_samples)
    paths = len(res[0].th)
    t_out = np.full(paths, np.nan)
    ok_out = np.zeros(paths, dtype=bool)
    n_max = max(k, int(math.ceil((settle.timeout_s - settle.dwell_s) / pace.sample_s - 1e-9)) + 1)
    tail = [np.zeros((paths, 0)) for _ in res]   # the last k-1 samples of the previous chunk
    j0, chunk = 0, 16                             # most settles end within a few samples
    while j0 < n_max:
        j = np.arange(j0, min(n_max, j0 + chunk))
        j0, chunk = j0 + len(j), 2 * chunk
        t = settle.dwell_s + pace.sample_s * j
        ok = np.ones((paths, len(j)), dtype=bool)
        for i, r in enumerate(res):
            c = np.concatenate([tail[i], r.counts(t, rng)], axis=1)
            tail[i] = c[:, -(k - 1):]
            m = c.shape[1] - (k - 1)                     # windows ending at each new sample
            hi, lo = c[:, k - 1:].copy(), c[:, k - 1:].copy()
            for back in range(1, k):
                np.maximum(hi, c[:, k - 1 - back:k - 1 - back + m], out=hi)
                np.minimum(lo, c[:, k - 1 - back:k - 1 - back + m], out=lo)
            spread = hi - lo
            full = np.zeros((paths, len(j)), dtype=bool)
            full[:, len(j) - spread.shape[1]:] = spread <= settle.counts
            ok &= full
        ok &= j >= k - 1
        stop = ok | (t >= settle.timeout_s - 1e-12)[None, :]
        todo = np.isnan(t_out)
        hit = todo & stop.any(axis=1)
        first = np.argmax(stop, axis=1)
        t_out[hit] = t[first[hit]]
        ok_out[hit] = ok[hit, first[hit]]
        if not np.isnan(t_out).any():
            break
    t_out[np.isnan(t_out)] = settle.dwell_s + pace.sample_s * (n_max - 1)
    return t_out, ok_out


APPROACH_SIGN = {"direct": 0, "positive": 1, "negative": -1}
SWEEP_NOTE = ("a sweep estimate is not yet reliable: it counts cruising through each row, "
              "the engine steps a sweep frame to frame")
SETTLE_PATHS = 256  # noise realisations the encoder-settle model averages (its mean to ~sd/16)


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


@dataclass(frozen=True)
class Estimate:
    """A plan's duration estimate, totals over its frames (s unless said)."""

    slew_s: float                 # moves (overshoot legs included), as the engine sees them
    settle_s: float               # expected settles
    settle_sd_s: float            # spread (1 sd) of the settle total over encoder noise
    settle_range_s: tuple         # least and greatest settle total over the realisations
    overhead_s: float             # frame_overhead_s per frame
    approach_moves: int           # frames with an overshoot leg
    settle_timeouts: float        # frames expected to time out the settle rule


def _timing(frames, scene: Scene, rig: RigConfig, pace: Pacing) -> Estimate:
    """The estimate over the frames as the engine would run them (module docstring)."""
    ax_ns, ax_ew = rig.axes["ns"], rig.axes["ew"]
    sn = np.array([0] + [f.steps_ns for f in frames], dtype=float)  # start at home (step 0)
    se = np.array([0] + [f.steps_ew for f in frames], dtype=float)
    dn, de = np.diff(sn), np.diff(se)
    prev, tgt = np.column_stack([sn[:-1], se[:-1]]), np.column_stack([sn[1:], se[1:]])
    sign = APPROACH_SIGN[getattr(scene, "approach", "direct")]
    unknown = np.zeros(tgt.shape, dtype=bool)
    unknown[:1] = True  # after homing the engine does not know which side each axis came from
    via, need = approach_points(prev, tgt, sign, overshoot_steps(scene, rig) if sign else 0,
                                unknown)
    extra = need.any(axis=1)  # frames with an overshoot leg: there and back, two moves
    leg1, leg2 = via - prev, tgt - via
    st = scene.settle
    override = getattr(rig, "settle_estimate_s", None)
    model = st.kind == "encoder" and override is None
    res = rng = None
    if model:
        res = [_Resonance(rig.axes[r], rig.encoders[r], SETTLE_PATHS) for r in ("ns", "ew")]
        rng = np.random.default_rng(0)  # a fixed draw: the same plan gives the same estimate
        # the run starts after homing: the ring of its final approach (earlier legs have
        # decayed over it), seen done at some poll after the profile's end
        for role, r in zip(("ns", "ew"), res):
            ax = rig.axes[role]
            for dur, a in move_phases(ax.home_approach_steps, ax.home_speed, ax.accel):
                r.run(a, dur)
        seen = rng.uniform(0.0, pace.poll_s, SETTLE_PATHS)
        for r in res:
            r.run(0.0, seen)
    sweep = scene.pattern == "sweep"
    move_s = 0.0
    settle_paths = np.zeros(SETTLE_PATHS if model else 1)
    timeouts = np.zeros_like(settle_paths)
    for i, fr in enumerate(frames):
        legs = [leg1[i], leg2[i]] if extra[i] else [leg1[i]]
        if sweep and not fr.settle and not extra[i]:
            # inside a sweep row: cruise, no ramps (not what the engine does yet: see
            # SWEEP_NOTE)
            move_s += max(abs(dn[i]) / ax_ns.max_speed, abs(de[i]) / ax_ew.max_speed)
            _legs_time(legs, rig, res, pace)
            continue
        move_s += _legs_time(legs, rig, res, pace)
        if not fr.settle:
            continue
        if st.kind == "dwell":
            t = st.dwell_s
        elif override is not None:
            t = min(st.timeout_s, max(st.dwell_s, override))
        else:
            t, ok = _encoder_settle(res, st, pace, rng)
            timeouts += ~ok
        settle_paths += t
        if res is not None:
            for r in res:
                r.run(0.0, t)
    return Estimate(float(move_s), float(settle_paths.mean()), float(settle_paths.std()),
                    (float(settle_paths.min()), float(settle_paths.max())),
                    len(frames) * rig.frame_overhead_s, int(extra.sum()), float(timeouts.mean()))


# --------------------------------------------------------------------------- regions

def region_geometry(scene: Scene, mounting=None):
    """The scene's region as a shapely geometry in (ew, ns) rad (a Point for point scenes,
    a MultiPoint for grids); ``mounting`` (3x3, the rig's; None = default) places the Earth."""
    reg = scene.region
    if reg.kind == "box":
        return shapely.box(reg.ew_min, reg.ns_min, reg.ew_max, reg.ns_max)
    if reg.kind == "full_disk":
        return cov.earth_disk(mounting=mounting)
    if reg.kind == "sector":
        poly, visible = cov.sector_outline(reg.lat_min, reg.lat_max, reg.lon_min, reg.lon_max,
                                           scene.sub_lon, mounting=mounting)
        if not visible:
            raise InputError(f"sector extends beyond the Earth's limb seen from sub_lon_deg = "
                             f"{math.degrees(scene.sub_lon):g}; keep it on the visible disk",
                             f"{scene.path}:region")
        return poly
    if reg.kind == "point":
        return shapely.Point(reg.ew, reg.ns)
    ew = np.linspace(reg.ew_min, reg.ew_max, reg.n_ew)
    ns = np.linspace(reg.ns_max, reg.ns_min, reg.n_ns)
    g_ew, g_ns = np.meshgrid(ew, ns)
    return shapely.MultiPoint(np.column_stack([g_ew.ravel(), g_ns.ravel()]))


def _leave_out_reason(scene: Scene) -> str:
    return {"full_disk": "sees only space", "sector": "outside the sector",
            "box": "outside the box"}.get(scene.region.kind, "outside the region")


# --------------------------------------------------------------------------- planning

def _grid(bounds, frame_ew, frame_ns, step_ew, step_ns, where: str):
    """Rows (north to south) of frame centres covering the bounding box, centred on it."""
    ew0, ns0, ew1, ns1 = bounds
    n_ew = frames_along(ew1 - ew0, frame_ew, step_ew)
    n_ns = frames_along(ns1 - ns0, frame_ns, step_ns)
    if n_ew * n_ns > MAX_FRAMES:
        raise InputError(f"plan would need {n_ew} x {n_ns} = {n_ew * n_ns} candidate frames, "
                         f"more than the limit of {MAX_FRAMES}; use larger frames", where)
    ew = 0.5 * (ew0 + ew1) + (np.arange(n_ew) - (n_ew - 1) / 2) * step_ew
    ns = 0.5 * (ns0 + ns1) - (np.arange(n_ns) - (n_ns - 1) / 2) * step_ns  # north first
    g_ew, g_ns = np.meshgrid(ew, ns)
    rows = np.repeat(np.arange(n_ns), n_ew)
    return g_ew.ravel(), g_ns.ravel(), rows


def _serpentine(ew, rows):
    """Visit order: row by row, alternating E/W direction (even rows west to east)."""
    key_ew = np.where(rows % 2 == 0, ew, -ew)
    return np.lexsort((key_ew, rows))


def _inverse(mirror, ew, ns, near):
    b, a = mirror.inverse(np.asarray(ew, float), np.asarray(ns, float), near=near)
    return np.asarray(np.ma.filled(b, np.nan), float), np.asarray(np.ma.filled(a, np.nan), float)


def _inverse_chain(mirror, ew, ns, start):
    """Mechanical angles for targets in visit order, each on the branch nearest the previous
    frame's solution (the first nearest ``start``).

    The sequential definition x_i = inverse(t_i, near=x_{i-1}) is solved as a fixed point of
    the vectorised map x = inverse(t, near=shift(x)): each pass settles at least one more
    leading frame, and without branch switches the second pass already changes nothing.
    """
    n = len(ew)
    if n == 0:
        return np.empty(0), np.empty(0)
    beta, alpha = _inverse(mirror, ew, ns, start)
    for _ in range(8):
        ok = np.isfinite(beta) & np.isfinite(alpha)
        # "previous" = the last reachable frame before each one (or the start pose)
        last = np.maximum.accumulate(np.where(ok, np.arange(n), -1))
        prev = np.concatenate([[-1], last[:-1]])
        nb = np.where(prev >= 0, beta[np.maximum(prev, 0)], start[0])
        na = np.where(prev >= 0, alpha[np.maximum(prev, 0)], start[1])
        b2, a2 = _inverse(mirror, ew, ns, (nb, na))
        same = np.array_equal(b2, beta, equal_nan=True) and np.array_equal(a2, alpha, equal_nan=True)
        beta, alpha = b2, a2
        if same:
            return beta, alpha
    # many branch switches: settle the rest one frame at a time
    near = start
    for i in range(n):
        b, a = _inverse(mirror, ew[i:i + 1], ns[i:i + 1], near)  # arrays: NaN, not a raise
        beta[i], alpha[i] = float(b[0]), float(a[0])
        if np.isfinite(beta[i]) and np.isfinite(alpha[i]):
            near = (beta[i], alpha[i])
    return beta, alpha


FOOTPRINT_CHUNK = 2048  # poses forward-modelled at once: bounds the (N, K, 3) temporaries


def _poses_footprints(scene: Scene, beta, alpha, directions):
    """Footprint polygons, image rotations and soundness (no grazing edge ray, a valid
    polygon) of frames at poses (beta, alpha), ``FOOTPRINT_CHUNK`` poses at a time: the
    edge rays of a frame are K x 3 floats several times over (~4.5 KB a frame at K = 64),
    kept for one chunk only, so planning memory per frame is what the plan keeps."""
    beta, alpha = np.asarray(beta, float).reshape(-1), np.asarray(alpha, float).reshape(-1)
    n = len(beta)
    polys = np.empty(n, dtype=object)
    rot, sound = np.empty(n), np.empty(n, dtype=bool)
    for i in range(0, n, FOOTPRINT_CHUNK):
        j = min(n, i + FOOTPRINT_CHUNK)
        f = scene.mirror.forward(beta[i:j], alpha[i:j])
        los = np.asarray(f.los, float).reshape(-1, 3)
        polys[i:j] = cov.polygons(cov.footprints(los, directions))
        sound[i:j] = ~cov.grazing(los, directions) & shapely.is_valid(polys[i:j])
        rot[i:j] = np.asarray(f.rotation, float).reshape(-1)
    return polys, rot, sound


def _unsound(scene: Scene, ew, ns, sound, key: str = "region"):
    if not np.all(sound):
        i = int(np.argmin(sound))
        raise UnreachableError(f"the frame at ew {math.degrees(ew[i]):.4f} deg, ns "
                               f"{math.degrees(ns[i]):.4f} deg grazes the target plane (its "
                               f"footprint is not a proper polygon)", f"{scene.path}:{key}")


def plan_grid(scene: Scene, rig_cfg: RigConfig, region, step_ew: float, step_ns: float,
              directions=None) -> dict:
    """One planning pass at a fixed grid step (rad): the frames kept, in visit order, their
    poses and footprints, what was left out and the region's uncovered area (rad^2)."""
    if directions is None:
        directions = cov.detector_directions(scene.frame_ew, scene.frame_ns)
    home = (rig_cfg.axes["ns"].home, rig_cfg.axes["ew"].home)
    # a shrunk step says the footprints cover less than a nominal frame: count frames with
    # the frame shrunk alike, or a region at most one frame wide keeps its single frame
    # however small the step gets (frames_along gives 1 whenever width <= frame)
    k_ew = min(1.0, step_ew / (scene.frame_ew * (1 - scene.overlap)))
    k_ns = min(1.0, step_ns / (scene.frame_ns * (1 - scene.overlap)))
    g_ew, g_ns, g_rows = _grid(region.bounds, scene.frame_ew * k_ew, scene.frame_ns * k_ns,
                               step_ew, step_ns, f"{scene.path}:frame")
    why = Counter()
    # candidate poses on the branch nearest home (vectorised), to find what is needed
    b0, a0 = _inverse(scene.mirror, g_ew, g_ns, home)
    ok = np.isfinite(b0) & np.isfinite(a0)
    polys0 = np.full(len(g_ew), None, dtype=object)
    if ok.any():
        polys0[ok], _, sound = _poses_footprints(scene, b0[ok], a0[ok], directions)
        ok[ok] = sound  # a frame whose edge rays graze the target plane cannot be used
    why["unreachable"] = int(np.sum(~ok))
    touch = np.zeros(len(g_ew), dtype=bool)
    shapely.prepare(region)
    hit = np.zeros(len(g_ew), dtype=bool)
    hit[ok] = shapely.intersects(region, polys0[ok])
    inner = np.zeros(len(g_ew), dtype=bool)
    inner[hit] = shapely.contains_properly(region, polys0[hit])
    edge = hit & ~inner  # only frames across the boundary need the area of the overlap
    touch[inner] = True
    touch[edge] = shapely.area(shapely.intersection(polys0[edge], region)) > 0.0
    why[_leave_out_reason(scene)] = int(np.sum(ok & ~touch))
    polys0 = hit = inner = edge = None  # the candidates' footprints: not needed any more
    keep = np.flatnonzero(touch)
    order = keep[_serpentine(g_ew[keep], g_rows[keep])]
    ew, ns, rows = g_ew[order], g_ns[order], g_rows[order]
    # final poses: each on the branch nearest the previous frame, footprints at those poses
    beta, alpha = _inverse_chain(scene.mirror, ew, ns, home)
    if len(ew):
        polys, rot, sound = _poses_footprints(scene, beta, alpha, directions)
        _unsound(scene, ew, ns, sound)
        union = shapely.union_all(polys)
    else:
        polys, rot, union = np.array([], dtype=object), np.array([]), shapely.Polygon()
    return {"ew": ew, "ns": ns, "rows": rows, "beta": beta, "alpha": alpha, "polys": polys,
            "rotation": rot, "candidates": len(g_ew),
            "unreachable": np.column_stack([g_ew[~ok], g_ns[~ok]]),
            "why": Counter({k: v for k, v in why.items() if v}),
            "uncovered": float(region.difference(union).area)}


BOUNDS_SAMPLES = 33  # points per side of the ring _refuse_from_bounds checks
BOUNDS_MARGIN = 0.1  # ... and how much wider than a frame the centres that may cover one


def bounds_ring(scene: Scene, region, n: int = BOUNDS_SAMPLES):
    """(ew, ns) rad of the region's points one frame inside the edges of its bounding box:
    the ring of that box shrunk by a frame (collapsed to the middle where the region is
    less than two frames across), ``n`` points a side, those inside the region."""
    ew0, ns0, ew1, ns1 = region.bounds
    fe, fn = scene.frame_ew, scene.frame_ns
    e0, e1 = (ew0 + fe, ew1 - fe) if ew1 - ew0 > 2 * fe else ((ew0 + ew1) / 2,) * 2
    n0, n1 = (ns0 + fn, ns1 - fn) if ns1 - ns0 > 2 * fn else ((ns0 + ns1) / 2,) * 2
    t = np.linspace(0.0, 1.0, n)
    ew = np.concatenate([e0 + t * (e1 - e0), e0 + t * (e1 - e0), np.full(n, e0), np.full(n, e1)])
    ns = np.concatenate([np.full(n, n0), np.full(n, n1), n0 + t * (n1 - n0), n0 + t * (n1 - n0)])
    inside = shapely.contains_xy(region, ew, ns) | shapely.intersects_xy(region, ew, ns)
    return ew[inside], ns[inside]


def _refuse_from_bounds(scene: Scene, rig_cfg: RigConfig, region, home) -> None:
    """Refuse a region beyond the mirror's reach or the rig's soft limits from its bounds,
    before any frame is built (a +-89 deg box of 0.7 deg frames once planned ~94 000
    candidates, 34 s and 0.9 GB, before being refused).

    The points checked (:func:`bounds_ring`) lie in the region a whole frame inside its
    bounding box. A frame covering such a point has its centre within about half a frame of
    it: a point is refused when every centre of that box, widened by ``BOUNDS_MARGIN`` for
    the footprints' distortion (sampled 5 x 5), is beyond the mirror's reach, or beyond the
    soft limits: then every plan needs such a frame. Regions that pass are planned and every
    frame checked as before (``Plan.check_limits``): this only makes the clear cases fast."""
    ew, ns = bounds_ring(scene, region)
    if not len(ew):
        return
    g = np.linspace(-0.5, 0.5, 5) * (1.0 + BOUNDS_MARGIN)
    de, dn = (a.ravel() for a in np.meshgrid(g * scene.frame_ew, g * scene.frame_ns))
    ce, cn = ew[:, None] + de[None, :], ns[:, None] + dn[None, :]   # (P, 25) centres
    beta, alpha = _inverse(scene.mirror, ce.ravel(), cn.ravel(), home)
    beta, alpha = beta.reshape(ce.shape), alpha.reshape(ce.shape)
    reach = np.isfinite(beta) & np.isfinite(alpha)
    bad = ~reach.any(axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise UnreachableError(f"the region reaches ew {math.degrees(ew[i]):.4f} deg, ns "
                               f"{math.degrees(ns[i]):.4f} deg a frame inside its edge: no frame "
                               f"that could cover it is within the mirror's reach",
                               f"{scene.path}:region")
    (lo_n, hi_n), (lo_e, hi_e) = rig_cfg.axes["ns"].soft_limits, rig_cfg.axes["ew"].soft_limits
    with np.errstate(invalid="ignore"):
        within = reach & (beta >= lo_n) & (beta <= hi_n) & (alpha >= lo_e) & (alpha <= hi_e)
    out = ~within.any(axis=1)
    if out.any():
        i = int(np.argmax(out))
        b, a = beta[i, 12], alpha[i, 12]  # the point itself (the middle of the 5 x 5)
        axis, name, ang, lo, hi = (("ns", "beta", b, lo_n, hi_n) if not lo_n <= b <= hi_n
                                   else ("ew", "alpha", a, lo_e, hi_e))
        raise InputError(
            f"the region of {scene.path} reaches ew {math.degrees(ew[i]):.4f} deg, ns "
            f"{math.degrees(ns[i]):.4f} deg a frame inside its edge, which needs the {axis} "
            f"axis at {name} = {math.degrees(ang):.4f} deg, beyond its soft limits "
            f"[{math.degrees(lo):g}, {math.degrees(hi):g}] deg (and so does every frame that "
            f"could cover it)", f"{rig_cfg.path}:axes.{axis}.soft_limits_deg")


def make_plan(scene: Scene, rig_cfg: RigConfig, options=None) -> Plan:
    """Plan the scene on the rig: ordered frames, what was left out, coverage, duration.
    ``options`` (``EngineOptions``; None: the engine's defaults) paces the estimate."""
    check_lost_step_threshold(scene, rig_cfg)
    mounting = getattr(rig_cfg, "mounting", None)  # the rig's imager mounting (None: default)
    region = region_geometry(scene, mounting)
    directions = cov.detector_directions(scene.frame_ew, scene.frame_ns)
    home = (rig_cfg.axes["ns"].home, rig_cfg.axes["ew"].home)
    kind = scene.region.kind

    if kind in ("point", "grid"):
        pts = np.array([region.coords[0]]) if kind == "point" else \
            np.array([[p.x, p.y] for p in region.geoms])
        ew, ns = pts[:, 0], pts[:, 1]
        if kind == "grid":  # points as rows north to south, serpentine
            ns_levels = np.unique(np.round(ns, 12))[::-1]
            rows = np.searchsorted(-ns_levels, -np.round(ns, 12))
        else:
            rows = np.zeros(1, dtype=int)
        order = _serpentine(ew, rows)
        ew, ns, rows = ew[order], ns[order], rows[order]
        beta, alpha = _inverse_chain(scene.mirror, ew, ns, home)
        bad = ~(np.isfinite(beta) & np.isfinite(alpha))
        if bad.any():
            i = int(np.argmax(bad))
            raise UnreachableError(f"target ew {math.degrees(ew[i]):.4f} deg, ns "
                                   f"{math.degrees(ns[i]):.4f} deg is not reachable by the mirror",
                                   f"{scene.path}:region")
        polys, rot, sound = _poses_footprints(scene, beta, alpha, directions)
        _unsound(scene, ew, ns, sound)
        covered = shapely.contains_xy(polys, ew, ns)
        coverage = Coverage(0.0, float(np.sum(~covered)), 0.0, 1, 0.0, 0.0)
        candidates, left_out, why = len(ew), 0, Counter()
    else:
        _refuse_from_bounds(scene, rig_cfg, region, home)
        region_area = region.area
        tol = UNCOVERED_TOL * region_area
        bounds = region.bounds
        step_ew = scene.frame_ew * (1 - scene.overlap)
        step_ns = scene.frame_ns * (1 - scene.overlap)
        for iteration in range(1, MAX_ITERATIONS + 1):
            g = plan_grid(scene, rig_cfg, region, step_ew, step_ns, directions)
            ew, ns, rows, beta, alpha, polys, rot = (g[k] for k in (
                "ew", "ns", "rows", "beta", "alpha", "polys", "rotation"))
            why, uncovered = g["why"], g["uncovered"]
            if uncovered <= tol:
                break
            if len(g["unreachable"]):  # a finer grid cannot help: say which target
                e, n = np.degrees(g["unreachable"][0])
                raise UnreachableError(f"the region is not covered and {len(g['unreachable'])} "
                                       f"frame(s) are beyond the mirror's reach, e.g. ew "
                                       f"{e:.4f} deg, ns {n:.4f} deg", f"{scene.path}:region")
            step_ew *= SHRINK
            step_ns *= SHRINK
            # this pass's frames and footprints go before the next pass makes its own
            g = ew = ns = rows = beta = alpha = polys = rot = None
        else:
            raise InputError(f"could not cover the region after {MAX_ITERATIONS} iterations "
                             f"({uncovered / _DEG ** 2:.3g} deg^2 uncovered; unreachable targets?)",
                             f"{scene.path}:region")
        coverage = Coverage(region_area, uncovered, tol, iteration, step_ew, step_ns)
        candidates = g["candidates"]
        left_out = sum(why.values())

    looks = _order_looks(_space_looks(scene, directions, home, mounting), rig_cfg, home,
                         (beta[0], alpha[0]) if len(ew) else home)
    frames, fps = [], []
    steps = lambda axis, ang: rig_cfg.axes[axis].to_steps(ang)  # noqa: E731
    s_ns, s_ew = steps("ns", np.asarray(beta)), steps("ew", np.asarray(alpha))
    n_img = len(ew)
    total = (n_img + len(looks)) * scene.repeats
    if total > MAX_FRAMES:  # the load-time count is of the first pass; a finer one has more
        raise InputError(f"plan would have {total} frames (({n_img} + {len(looks)} space looks) "
                         f"x {scene.repeats} repeats), more than the limit of {MAX_FRAMES}; use "
                         f"larger frames, a smaller region, fewer repeats or space looks",
                         f"{scene.path}:frame")
    for rep in range(scene.repeats):
        for (lew, lns, lb, la, lrot, lpoly) in looks:
            frames.append(Frame(len(frames), lew, lns, lb, la, steps("ns", lb), steps("ew", la),
                                rep, "space", -1, True, lrot))
            fps.append(lpoly)
        # odd repeats run the pass backwards: no long slew back to the first frame
        idx = range(n_img) if rep % 2 == 0 else range(n_img - 1, -1, -1)
        prev_row = None
        for i in idx:
            settle = scene.pattern != "sweep" or rows[i] != prev_row
            prev_row = rows[i]
            frames.append(Frame(len(frames), float(ew[i]), float(ns[i]), float(beta[i]),
                                float(alpha[i]), int(s_ns[i]), int(s_ew[i]), rep, "image",
                                int(rows[i]), bool(settle), float(rot[i])))
            fps.append(polys[i])
    return Plan(scene, rig_cfg.name, frames, candidates, left_out, dict(why), coverage,
                region, fps, mounting, rig_cfg, None if options is None else Pacing.of(options))


def _order_looks(looks, rig: RigConfig, home, first):
    """Visit order of the space looks minimising home -> looks -> first image frame (by
    slew time; exhaustive for up to 6 looks, as given beyond that)."""
    if len(looks) < 2 or len(looks) > 6:
        return looks
    import itertools

    def slew(p, q):
        return max(float(move_time((q[0] - p[0]) * rig.axes["ns"].steps_per_rad,
                                   rig.axes["ns"].max_speed, rig.axes["ns"].accel)),
                   float(move_time((q[1] - p[1]) * rig.axes["ew"].steps_per_rad,
                                   rig.axes["ew"].max_speed, rig.axes["ew"].accel)))

    def cost(perm):
        pts = [home] + [(looks[i][2], looks[i][3]) for i in perm] + [first]
        return sum(slew(p, q) for p, q in zip(pts, pts[1:]))

    best = min(itertools.permutations(range(len(looks))), key=cost)
    return [looks[i] for i in best]


def _space_looks(scene: Scene, directions, home, mounting=None):
    """Space-look frames the scene asks for; each must be reachable and see no Earth."""
    if not scene.space_looks:
        return []
    pts = np.array(scene.space_looks)
    b, a = _inverse(scene.mirror, pts[:, 0], pts[:, 1], home)
    out = []
    disk = cov.earth_disk(mounting=mounting) if scene.geostationary else None
    ok = np.isfinite(b) & np.isfinite(a)
    polys = np.full(len(pts), None, dtype=object)
    rot = np.zeros(len(pts))
    if ok.any():
        polys[ok], rot[ok], sound = _poses_footprints(scene, b[ok], a[ok], directions)
        ok[ok] = sound
    for i, (ew, ns) in enumerate(scene.space_looks):
        key = f"{scene.path}:scan.space_looks_deg[{i}]"
        if not ok[i]:
            raise UnreachableError(f"space look at ew {math.degrees(ew):g} deg, ns "
                                   f"{math.degrees(ns):g} deg is not reachable by the mirror", key)
        if disk is not None and shapely.intersects(polys[i], disk):
            raise InputError(f"space look at ew {math.degrees(ew):g} deg, ns {math.degrees(ns):g} "
                             f"deg sees the Earth; a space look must see only space", key)
        out.append((float(ew), float(ns), float(b[i]), float(a[i]), float(rot[i]), polys[i]))
    return out
