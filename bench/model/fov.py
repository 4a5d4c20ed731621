"""The mechanical range a mirror needs to cover a rectangular field of view."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bench.model.errors import ModelInputError as InputError
from bench.model.errors import UnreachableError, real_scalar


@dataclass(frozen=True)
class FovRange:
    """Largest |β|, |α| and |δ| (radians) over the field, and the optical angles
    ``(ew, ns)`` (radians) where each occurs."""

    beta_max: float
    alpha_max: float
    rotation_max: float
    beta_at: tuple
    alpha_at: tuple
    rotation_at: tuple


def _quantities(mirror, ew, ns):
    b, a, ok = mirror.inverse(ew, ns, return_mask=True)
    d = mirror.forward(np.where(ok, b, 0.0), np.where(ok, a, 0.0)).rotation
    return ok, (np.abs(b), np.abs(a), np.where(ok, np.abs(d), np.nan))


def _refine(mirror, k, e, n, he, hn, E, N, steps=9):
    """Zoom on a maximum of quantity k around (e, n): a steps x steps grid over the cell
    (clipped to the field), re-centred on its best point, shrunk 4x, until below 1e-13 rad."""
    best = None
    while True:
        es = np.linspace(max(-E, e - he), min(E, e + he), steps)
        ns_ = np.linspace(max(-N, n - hn), min(N, n + hn), steps)
        ge, gn = np.meshgrid(es, ns_, indexing="ij")
        ok, q = _quantities(mirror, ge, gn)
        if not ok.all():
            bad = np.argwhere(~ok)[0]
            _unreachable(mirror, ge[tuple(bad)], gn[tuple(bad)])
        idx = np.unravel_index(np.argmax(q[k]), ge.shape)
        val, e, n = float(q[k][idx]), float(ge[idx]), float(gn[idx])
        if best is None or val >= best[0]:
            best = (val, e, n)
        he, hn = he / 4, hn / 4
        if max(he, hn) < 1e-13:
            return best


def _unreachable(mirror, e, n):
    raise UnreachableError(
        f"field point ew={math.degrees(e):.6g}°, ns={math.degrees(n):.6g}° is out of reach of the "
        f"{mirror.name} mirror", where="fov_range")


def fov_range(mirror, fov_ew: float, fov_ns: float, *, n_edge: int = 2001, n_grid: int = 101) -> FovRange:
    """Largest |β|, |α|, |δ| needed over the field ``fov_ew`` x ``fov_ns`` (full widths,
    radians, centred on 0): the boundary densely (``n_edge`` per edge) and the interior
    (``n_grid``²) sampled, then each maximum refined by zooming in. Raises
    ``UnreachableError`` if part of the field is out of reach."""
    E = real_scalar(fov_ew, "fov_range fov_ew") / 2
    N = real_scalar(fov_ns, "fov_range fov_ns") / 2
    edge_f = real_scalar(n_edge, "fov_range n_edge")  # checked as floats, then taken as ints
    grid_f = real_scalar(n_grid, "fov_range n_grid")
    if not (math.isfinite(E) and math.isfinite(N)) or E < 0 or N < 0:
        raise InputError(f"field of view must be finite and >= 0, got {fov_ew!r} x {fov_ns!r}", where="fov_range")
    if int(edge_f) != edge_f or int(grid_f) != grid_f or edge_f < 2 or grid_f < 2:
        raise InputError(f"n_edge and n_grid must be integers >= 2, got {edge_f!r}, {grid_f!r}", where="fov_range")
    if E >= math.pi / 2 or N >= math.pi / 2:
        raise UnreachableError(f"field of view {math.degrees(2 * E):.6g}° x {math.degrees(2 * N):.6g}° "
                               "reaches the target plane's horizon (half width >= 90°)", where="fov_range")
    n_edge, n_grid = int(edge_f), int(grid_f)
    t = np.linspace(-1.0, 1.0, n_edge)
    edges = [(t * E, np.full_like(t, N)), (t * E, np.full_like(t, -N)),
             (np.full_like(t, E), t * N), (np.full_like(t, -E), t * N)]
    g = np.linspace(-1.0, 1.0, n_grid)
    ge, gn = np.meshgrid(g * E, g * N, indexing="ij")
    sets = edges + [(ge.ravel(), gn.ravel())]
    he, hn = 2 * E / (n_grid - 1), 2 * N / (n_grid - 1)
    results: list[tuple[float, float, float]] = []
    evaluated = []
    for es, ns_ in sets:
        ok, q = _quantities(mirror, es, ns_)
        if not ok.all():
            i = int(np.argmin(ok))
            _unreachable(mirror, es[i], ns_[i])
        evaluated.append((es, ns_, q))
    for k in range(3):
        best: tuple[float, float, float] | None = None
        for es, ns_, q in evaluated:
            i = int(np.argmax(q[k]))
            cand = _refine(mirror, k, float(es[i]), float(ns_[i]), he, hn, E, N)
            if best is None or cand[0] > best[0]:
                best = cand
        assert best is not None  # evaluated holds the four edges and the interior
        results.append(best)
    (bm, *bat), (am, *aat), (dm, *dat) = results
    return FovRange(bm, am, dm, tuple(bat), tuple(aat), tuple(dat))
