"""One planning pass at a fixed grid step: the candidate frame centres on a grid in optical
angles, their poses from the model's inverse (each on the branch nearest the previous frame),
their true footprints, the frames left out and the region's uncovered area
(:func:`plan_grid`); :mod:`bench.scene.planner` shrinks the step until the region is
covered."""
from __future__ import annotations

import math
from collections import Counter

import numpy as np
import shapely

from bench.errors import InputError, UnreachableError
from bench.scene import coverage as cov
from bench.scene.config import MAX_FRAMES, RigConfig, Scene, frames_along


def _leave_out_reason(scene: Scene) -> str:
    return {"full_disk": "sees only space", "sector": "outside the sector",
            "box": "outside the box"}.get(scene.region.kind, "outside the region")


def grid_centres(bounds, frame_ew, frame_ns, step_ew, step_ns, where: str):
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


def serpentine(ew, rows):
    """Visit order: row by row, alternating E/W direction (even rows west to east)."""
    key_ew = np.where(rows % 2 == 0, ew, -ew)
    return np.lexsort((key_ew, rows))


def inverse(mirror, ew, ns, near):
    b, a = mirror.inverse(np.asarray(ew, float), np.asarray(ns, float), near=near)
    return np.asarray(np.ma.filled(b, np.nan), float), np.asarray(np.ma.filled(a, np.nan), float)


def inverse_chain(mirror, ew, ns, start):
    """Mechanical angles for targets in visit order, each on the branch nearest the previous
    frame's solution (the first nearest ``start``).

    The sequential definition x_i = inverse(t_i, near=x_{i-1}) is solved as a fixed point of
    the vectorised map x = inverse(t, near=shift(x)): each pass settles at least one more
    leading frame, and without branch switches the second pass already changes nothing.
    """
    n = len(ew)
    if n == 0:
        return np.empty(0), np.empty(0)
    beta, alpha = inverse(mirror, ew, ns, start)
    for _ in range(8):
        ok = np.isfinite(beta) & np.isfinite(alpha)
        # "previous" = the last reachable frame before each one (or the start pose)
        last = np.maximum.accumulate(np.where(ok, np.arange(n), -1))
        prev = np.concatenate([[-1], last[:-1]])
        nb = np.where(prev >= 0, beta[np.maximum(prev, 0)], start[0])
        na = np.where(prev >= 0, alpha[np.maximum(prev, 0)], start[1])
        b2, a2 = inverse(mirror, ew, ns, (nb, na))
        same = np.array_equal(b2, beta, equal_nan=True) and np.array_equal(a2, alpha, equal_nan=True)
        beta, alpha = b2, a2
        if same:
            return beta, alpha
    # many branch switches: settle the rest one frame at a time
    near = start
    for i in range(n):
        b, a = inverse(mirror, ew[i:i + 1], ns[i:i + 1], near)  # arrays: NaN, not a raise
        beta[i], alpha[i] = float(b[0]), float(a[0])
        if np.isfinite(beta[i]) and np.isfinite(alpha[i]):
            near = (beta[i], alpha[i])
    return beta, alpha


FOOTPRINT_CHUNK = 2048  # poses forward-modelled at once: bounds the (N, K, 3) temporaries


def poses_footprints(scene: Scene, beta, alpha, directions):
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


def refuse_unsound(scene: Scene, ew, ns, sound, key: str = "region"):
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
    g_ew, g_ns, g_rows = grid_centres(region.bounds, scene.frame_ew * k_ew, scene.frame_ns * k_ns,
                               step_ew, step_ns, f"{scene.path}:frame")
    why: Counter[str] = Counter()
    # candidate poses on the branch nearest home (vectorised), to find what is needed
    b0, a0 = inverse(scene.mirror, g_ew, g_ns, home)
    ok = np.isfinite(b0) & np.isfinite(a0)
    polys0 = np.full(len(g_ew), None, dtype=object)
    if ok.any():
        polys0[ok], _, sound = poses_footprints(scene, b0[ok], a0[ok], directions)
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
    del polys0, hit, inner, edge  # the candidates' footprints: not needed any more
    keep = np.flatnonzero(touch)
    order = keep[serpentine(g_ew[keep], g_rows[keep])]
    ew, ns, rows = g_ew[order], g_ns[order], g_rows[order]
    # final poses: each on the branch nearest the previous frame, footprints at those poses
    beta, alpha = inverse_chain(scene.mirror, ew, ns, home)
    if len(ew):
        polys, rot, sound = poses_footprints(scene, beta, alpha, directions)
        refuse_unsound(scene, ew, ns, sound)
        union = shapely.union_all(polys)
    else:
        polys, rot, union = np.array([], dtype=object), np.array([]), shapely.Polygon()
    return {"ew": ew, "ns": ns, "rows": rows, "beta": beta, "alpha": alpha, "polys": polys,
            "rotation": rot, "candidates": len(g_ew),
            "unreachable": np.column_stack([g_ew[~ok], g_ns[~ok]]),
            # every candidate left out (unreachable or off the region), (ew, ns) rad
            "left_out_at": np.column_stack([g_ew[~touch], g_ns[~touch]]),
            "why": Counter({k: v for k, v in why.items() if v}),
            "uncovered": float(region.difference(union).area)}
