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

The duration estimate is :mod:`bench.scene.estimate`'s, the move profiles and approach legs
:mod:`bench.scene.motion`'s.
"""
from __future__ import annotations

import functools
import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import shapely

from bench.scene import coverage as cov
from bench.scene import grid
from bench.scene.config import MAX_FRAMES, Region, RigConfig, Scene, check_lost_step_threshold
from bench.scene.estimate import Estimate, Pacing, estimate
from bench.scene.motion import APPROACH_SIGN, move_time, overshoot_steps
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
    pacing: Pacing | None = None                # Pacing of the estimate (None: the engine's)
    # where the candidates left out were, (ew, ns) rad, one pair per left-out candidate
    left_out_at: tuple = ()

    @functools.cached_property
    def estimate(self) -> Estimate:
        """The duration estimate (:mod:`bench.scene.estimate`), worked out when first asked for: a run
        needs the frames, not the estimate, and the encoder-settle model costs ms a frame."""
        assert self.rig is not None, "a plan's estimate needs the rig it was planned on (make_plan gives it)"
        if self.scene.pattern == "sweep":
            from bench.scene import sweep_estimate

            return sweep_estimate.estimate_sweep(self, self.rows, self.pacing or Pacing.of())
        return estimate(self.frames, self.scene, self.rig, self.pacing or Pacing.of())

    @functools.cached_property
    def rows(self) -> list:
        """A sweep plan's rows (:func:`bench.scene.sweep.plan_rows`, checked against the rig:
        InputError naming the scene key); empty for step-stare."""
        if self.scene.pattern != "sweep" or self.rig is None:
            return []
        from bench.scene import sweep

        return sweep.plan_rows(self)

    slew_s = property(lambda self: self.estimate.slew_s, doc="moves, as the engine sees them (s)")
    settle_s = property(lambda self: self.estimate.settle_s, doc="expected settles (s)")
    settle_sd_s = property(lambda self: self.estimate.settle_sd_s,
                           doc="spread (1 sd) of the settle total over encoder noise (s)")
    settle_range_s = property(lambda self: self.estimate.settle_range_s,
                              doc="least and greatest settle total over the realisations (s)")
    settle_timeouts = property(lambda self: self.estimate.settle_timeouts,
                               doc="frames expected to time out the settle rule")
    overhead_s = property(lambda self: self.estimate.overhead_s, doc="per-frame overhead (s)")
    bus_s = property(lambda self: self.estimate.bus_s,
                     doc="wire time and link latency of the engine's transactions (s)")
    approach_moves = property(lambda self: self.estimate.approach_moves,
                              doc="frames with an overshoot leg, as planned")

    @property
    def estimated_duration_s(self) -> float:
        """Slews + settles + per-frame overhead (s): the expected scan time."""
        return self.slew_s + self.settle_s + self.bus_s + self.overhead_s

    @property
    def estimate_note(self) -> str | None:
        """Why the estimate may not hold (None: it is :mod:`bench.scene.estimate`'s model)."""
        return None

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
            "bus_s": self.bus_s,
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


# --------------------------------------------------------------------------- regions

def _bounds(reg: Region) -> tuple[float, float, float, float]:
    """ew_min, ns_min, ew_max, ns_max (rad) of a box or grid region (the loader requires them)."""
    assert reg.ew_min is not None and reg.ew_max is not None
    assert reg.ns_min is not None and reg.ns_max is not None
    return reg.ew_min, reg.ns_min, reg.ew_max, reg.ns_max


def region_geometry(scene: Scene, mounting=None):
    """The scene's region as a shapely geometry in (ew, ns) rad (a Point for point scenes,
    a MultiPoint for grids); ``mounting`` (3x3, the rig's; None = default) places the Earth."""
    reg = scene.region
    if reg.kind == "box":
        ew0, ns0, ew1, ns1 = _bounds(reg)
        return shapely.box(ew0, ns0, ew1, ns1)
    if reg.kind == "full_disk":
        return cov.earth_disk(mounting=mounting)
    if reg.kind == "sector":
        assert scene.sub_lon is not None  # the loader requires sub_lon_deg of a sector
        poly, visible = cov.sector_outline(reg.lat_min, reg.lat_max, reg.lon_min, reg.lon_max,
                                           scene.sub_lon, mounting=mounting)
        if not visible:
            raise InputError(f"sector extends beyond the Earth's limb seen from sub_lon_deg = "
                             f"{math.degrees(scene.sub_lon):g}; keep it on the visible disk",
                             f"{scene.path}:region")
        return poly
    if reg.kind == "point":
        assert reg.ew is not None and reg.ns is not None  # the loader requires them
        return shapely.Point(reg.ew, reg.ns)
    ew0, ns0, ew1, ns1 = _bounds(reg)
    assert reg.n_ew is not None and reg.n_ns is not None  # the loader requires a grid's counts
    ew = np.linspace(ew0, ew1, reg.n_ew)
    ns = np.linspace(ns1, ns0, reg.n_ns)
    g_ew, g_ns = np.meshgrid(ew, ns)
    return shapely.MultiPoint(np.column_stack([g_ew.ravel(), g_ns.ravel()]))


# --------------------------------------------------------------------------- planning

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
    beta, alpha = grid.inverse(scene.mirror, ce.ravel(), cn.ravel(), home)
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
        order = grid.serpentine(ew, rows)
        ew, ns, rows = ew[order], ns[order], rows[order]
        beta, alpha = grid.inverse_chain(scene.mirror, ew, ns, home)
        bad = ~(np.isfinite(beta) & np.isfinite(alpha))
        if bad.any():
            i = int(np.argmax(bad))
            raise UnreachableError(f"target ew {math.degrees(ew[i]):.4f} deg, ns "
                                   f"{math.degrees(ns[i]):.4f} deg is not reachable by the mirror",
                                   f"{scene.path}:region")
        polys, rot, sound = grid.poses_footprints(scene, beta, alpha, directions)
        grid.refuse_unsound(scene, ew, ns, sound)
        covered = shapely.contains_xy(polys, ew, ns)
        coverage = Coverage(0.0, float(np.sum(~covered)), 0.0, 1, 0.0, 0.0)
        candidates, left_out, why = len(ew), 0, Counter[str]()
        left_out_at: tuple = ()
    else:
        _refuse_from_bounds(scene, rig_cfg, region, home)
        region_area = region.area
        tol = UNCOVERED_TOL * region_area
        step_ew = scene.frame_ew * (1 - scene.overlap)
        step_ns = scene.frame_ns * (1 - scene.overlap)
        for iteration in range(1, MAX_ITERATIONS + 1):
            g = grid.plan_grid(scene, rig_cfg, region, step_ew, step_ns, directions)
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
            del g, ew, ns, rows, beta, alpha, polys, rot
        else:
            raise InputError(f"could not cover the region after {MAX_ITERATIONS} iterations "
                             f"({uncovered / _DEG ** 2:.3g} deg^2 uncovered; unreachable targets?)",
                             f"{scene.path}:region")
        coverage = Coverage(region_area, uncovered, tol, iteration, step_ew, step_ns)
        candidates = g["candidates"]
        left_out = sum(why.values())
        left_out_at = tuple((float(e), float(n)) for e, n in g["left_out_at"])

    looks = _order_looks(_space_looks(scene, directions, home, mounting), rig_cfg, home,
                         (beta[0], alpha[0]) if len(ew) else home)
    frames: list[Frame] = []
    fps: list[shapely.Polygon] = []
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
                region, fps, mounting, rig_cfg, None if options is None else Pacing.of(options),
                left_out_at)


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
    b, a = grid.inverse(scene.mirror, pts[:, 0], pts[:, 1], home)
    out = []
    disk = cov.earth_disk(mounting=mounting) if scene.geostationary else None
    ok = np.isfinite(b) & np.isfinite(a)
    polys = np.full(len(pts), None, dtype=object)
    rot = np.zeros(len(pts))
    if ok.any():
        polys[ok], rot[ok], sound = grid.poses_footprints(scene, b[ok], a[ok], directions)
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
