"""Scalar paths of the model: one pose, one line of sight, one Earth point, in plain Python
floats (``math``), for per-frame use where numpy's per-call cost (a few µs per ufunc on
2-element arrays) is most of the work. The engine's per-frame comparison
(:func:`bench.analysis.compare.compare_frame`) runs on these.

Same numerics as the array path: every function repeats, operation for operation and in the
same order, what its array counterpart does per element (``Mirror.forward`` ->
``Forward.los`` / ``Forward.rotation``, ``los_from_scan_angles``, ``pointing_error``,
``earth_point``), with the same special values: NaN exactly where the array path gives NaN
(a non-finite input, a vector without a direction, an angle without a definition, a line of
sight that misses the Earth), never an exception where the array path returns NaN. Python
floats are IEEE doubles and ``math`` calls the platform's libm, as numpy's float64 ufuncs do
on this build (checked by tests/model/test_scalar.py), except:

- ``math.hypot`` is Python's own (it differs from libm's ``hypot`` by 1 ulp in about 0.6 % of
  cases), so ``earth_point`` calls libm's ``hypot`` through ctypes where it can be found
  (``math.hypot`` otherwise);
- the array path's sums of three products run through ``einsum`` and, for three or more
  vectors, ``matmul`` (BLAS, fused multiply-adds), whose summation order is numpy's and the
  BLAS build's business. The scalar path sums in the order numpy 2.x's einsum uses for a
  length-3 contraction (x² + z², then + y²) and sequentially for the mounting product (the
  order of numpy's own small-matrix loop), so a difference is a last-bit rounding of a sum:
  up to a few ulps of a unit-vector component, i.e. at most ~1e-15 rad in any angle, and
  1e-12 km in a ground distance (the tests' bound; on the default mounting, whose entries
  are 0 and ±1, the products are exact and only the einsum order remains).

The forward kernel of each Mirror is prepared once (``_make_kernel``: the normal's non-zero
terms and the mirror's coefficients, in the array path's order; no generated code) and kept
for the Mirror's life.

Inputs are Python floats (or ints); the validation of the array path (real numbers only, a
rotation matrix for the mounting, a finite sub-satellite longitude) is kept: anything that is
not a plain real number is handed to the array path's checks, which raise the same
``ModelInputError``.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import math
import weakref

from bench.model.earth import GEO_RADIUS, WGS84_A, WGS84_B, _check_mounting
from bench.model.errors import ModelInputError, real_scalar

_HALF_PI = math.pi / 2  # rounds below π/2, as the array path's np.pi / 2
_NAN3 = (math.nan, math.nan, math.nan)
_INF = math.inf


def _libm_hypot():
    """libm's hypot (what np.hypot calls), or math.hypot when it cannot be loaded."""
    try:
        name = ctypes.util.find_library("m")
        lib = ctypes.CDLL(name) if name else ctypes.CDLL(None)
        f = lib.hypot
        f.restype = ctypes.c_double
        f.argtypes = (ctypes.c_double, ctypes.c_double)
        if f(3.0, 4.0) != 5.0:  # pragma: no cover - a broken binding
            raise OSError("hypot binding")
        return f
    except (OSError, AttributeError, TypeError):  # pragma: no cover - no libm to load
        return math.hypot


_hypot = _libm_hypot()


def _real(x, where: str) -> float:
    """``x`` as a float: plain ints and floats (numpy floats too) at once, anything else
    through the array path's check (which raises ModelInputError for a non-real)."""
    t = type(x)
    if t is float:
        return x
    if t is int or isinstance(x, float):
        return float(x)
    return real_scalar(x, where)


# -- forward -------------------------------------------------------------------------------------

_KERNELS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _make_kernel(K):
    """``los(cb, sb, ca, sa)`` for the normal coefficients ``K`` (nested lists, K[k][i][j]):
    ``Mirror._normal_chunk`` term by term, zero terms left out as that function skips them,
    each operation in the array path's order (so the results are the same bits), then ``_sx``
    and the -2 n_x products of :func:`bench.model.forward.compute_los`. The terms are prepared once per Mirror."""
    plan = []
    for k in range(3):
        terms = []
        for i in range(3):
            c0, c1, c2 = (float(c) for c in K[k][i])
            if c0 == 0.0 and c1 == 0.0 and c2 == 0.0:
                continue
            terms.append((i, c0, c1, c2, c1 == 0.0 and c2 == 0.0))
        plan.append(tuple(terms))
    px, py, pz = plan

    def component(terms, fbs, ca, sa):
        acc = 0.0
        for i, c0, c1, c2, constant in terms:
            fb = fbs[i]
            if constant:  # h is a constant
                acc += c0 if fb is None else fb * c0
                continue
            if c1 != 0.0:
                h = ca * c1
                if c2 != 0.0:
                    h += sa * c2
            else:
                h = sa * c2
            if c0 != 0.0:
                h += c0
            if fb is not None:
                h *= fb
            acc += h
        return acc

    def los(cb, sb, ca, sa):
        fbs = (None, cb, sb)
        nx, ny, nz = component(px, fbs, ca, sa), component(py, fbs, ca, sa), component(pz, fbs, ca, sa)
        # _sx: (n_y - n_x)(n_y + n_x) + n_z²; then -2 n_x n_y, -2 n_x n_z
        t = nx * -2
        return ((ny - nx) * (ny + nx) + nz * nz, t * ny, t * nz)

    return los


def _kernel(mirror):
    """The mirror's forward kernel (prepared once per Mirror: a Mirror is immutable)."""
    f = _KERNELS.get(mirror)
    if f is None:
        f = _KERNELS[mirror] = _make_kernel(mirror._K_list)
    return f


def forward_los(mirror, beta: float, alpha: float) -> tuple[float, float, float]:
    """``Mirror.forward(beta, alpha).los`` for one pose, float64: a 3-tuple of floats (NaN
    for a non-finite angle, as the array path gives)."""
    return _forward_los(mirror, _real(beta, "Mirror.forward beta"), _real(alpha, "Mirror.forward alpha"))


def _forward_los(mirror, beta: float, alpha: float) -> tuple[float, float, float]:
    """forward_los on floats, unchecked."""
    # np.cos/np.sin of ±inf or NaN are NaN (math's raise for ±inf): NaN flows on from there
    if -_INF < beta < _INF:
        cb, sb = math.cos(beta), math.sin(beta)
    else:
        cb = sb = math.nan
    if -_INF < alpha < _INF:
        ca, sa = math.cos(alpha), math.sin(alpha)
    else:
        ca = sa = math.nan
    return _kernel(mirror)(cb, sb, ca, sa)


def rotation_of_los(s) -> float:
    """``Forward.rotation`` of one line of sight ``s`` (a unit 3-sequence from the forward
    model): atan2(v_z, -v_x), as the array path computes it from ``los`` alone."""
    sx, sy, sz = s
    nsy = -sy
    if sx > 0:
        t = (nsy * nsy + sz * sz) / (1 + sx)
    else:  # s_x <= 0 (or NaN): 1 - s_x directly
        t = 1 - sx
    t *= nsy
    return math.atan2(sz * nsy, t)


def forward(mirror, beta: float, alpha: float):
    """``(los, rotation)`` of ``Mirror.forward(beta, alpha)`` for one pose."""
    s = _forward_los(mirror, _real(beta, "Mirror.forward beta"), _real(alpha, "Mirror.forward alpha"))
    return s, rotation_of_los(s)


# -- scan angles and pointing errors -------------------------------------------------------------

def los_from_scan_angles(ew: float, ns: float) -> tuple[float, float, float]:
    """``bench.model.los_from_scan_angles`` for one pair: the unit line of sight, NaN where
    |ew| or |ns| is 90° or more (or NaN)."""
    return _los_from_scan_angles(_real(ew, "los_from_scan_angles ew"), _real(ns, "los_from_scan_angles ns"))


def _los_from_scan_angles(ew: float, ns: float) -> tuple[float, float, float]:
    """los_from_scan_angles on floats, unchecked."""
    if not (abs(ew) < _HALF_PI and abs(ns) < _HALF_PI):
        return _NAN3
    se, ce, sn, cn = math.sin(ew), math.cos(ew), math.sin(ns), math.cos(ns)
    t = ce * sn
    d = math.sqrt(cn * cn + t * t)
    return (se * cn / d, -ce * cn / d, t / d)


def _scaled(v):
    """``_blocks.scaled`` of one vector: divided by its largest |component|; NaN components
    as numpy gives them (a NaN anywhere: all NaN; ±inf: inf/inf NaN, finite/inf 0; zero: all
    NaN)."""
    x, y, z = v
    m = abs(x)
    t = abs(y)
    if t > m:
        m = t
    t = abs(z)
    if t > m:
        m = t
    if 0.0 < m < _INF and x == x and y == y and z == z:  # a finite non-zero vector
        return (x / m, y / m, z / m)
    if x != x or y != y or z != z:
        return _NAN3
    if m == 0.0:
        return _NAN3  # 0/0
    if m == _INF:
        return tuple(math.nan if abs(c) == _INF else c / m for c in (x, y, z))
    return (x / m, y / m, z / m)


def _vector(v, where):
    try:
        x, y, z = v
    except (TypeError, ValueError):
        x = y = z = None
    if type(x) is float and type(y) is float and type(z) is float:
        return x, y, z
    from bench.model.errors import vectors  # the array path's check and message

    arr = vectors(v, where)
    if arr.shape != (3,):
        raise ModelInputError(f"must be one vector of shape (3,), got {arr.shape}", where=where)
    return tuple(float(c) for c in arr)


def pointing_error(los_a, los_b) -> tuple[float, float, float]:
    """``bench.model.pointing_error`` of one pair of lines of sight (any length):
    ``(total, ew, ns)`` in radians, NaN where the array path gives NaN."""
    return _pointing_error(_vector(los_a, "pointing_error los_a"), _vector(los_b, "pointing_error los_b"))


def _pointing_error(a, b) -> tuple[float, float, float]:
    """pointing_error of two float 3-tuples, unchecked."""
    ax, ay, az = _scaled(a)
    bx, by, bz = _scaled(b)
    # np.cross: (a1 b2 - a2 b1, a2 b0 - a0 b2, a0 b1 - a1 b0)
    c0 = ay * bz - az * by
    c1 = az * bx - ax * bz
    c2 = ax * by - ay * bx
    # einsum "...i,...i->..." of a length-3 axis: (x² + z²) + y² (numpy 2.x's order)
    tot = math.atan2(math.sqrt((c0 * c0 + c2 * c2) + c1 * c1), (ax * bx + az * bz) + ay * by)
    nay, nby = -ay, -by
    # _plane_diff(ya, xa, yb, xb) = atan2(xb*ya - yb*xa, xa*xb + ya*yb)
    ew = math.atan2(nby * ax - bx * nay, nay * nby + ax * bx)
    ns = math.atan2(nby * az - bz * nay, nay * nby + az * bz)
    if nay == 0 or nby == 0:  # an angle without a definition: NaN, not atan2(0, 0) = 0
        if (ax == 0 and nay == 0) or (bx == 0 and nby == 0):
            ew = math.nan
        if (az == 0 and nay == 0) or (bz == 0 and nby == 0):
            ns = math.nan
    return tot, ew, ns


# -- the Earth -----------------------------------------------------------------------------------

_K_AB = WGS84_A / WGS84_B
_QC = GEO_RADIUS * GEO_RADIUS - WGS84_A * WGS84_A
_AA = WGS84_A * WGS84_A
_RR = GEO_RADIUS * GEO_RADIUS
_BA2 = (WGS84_B / WGS84_A) ** 2
_TWO_PI = 2 * math.pi
_DEFAULT_ROWS = ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0))  # earth.DEFAULT_MOUNTING
# mountings seen (by identity; kept alive so the id is not reused): tuples of tuples of
# floats are immutable, so their check is done once
_MOUNTINGS: dict[int, tuple] = {}


def mounting_rows(mounting) -> tuple:
    """The checked mounting as a tuple of three row tuples (``earth._check_mounting``'s
    refusals, by that function)."""
    if mounting is None:
        return _DEFAULT_ROWS
    hit = _MOUNTINGS.get(id(mounting))
    if hit is not None and hit[0] is mounting:
        return hit[1]
    rows = tuple(tuple(float(x) for x in r) for r in _check_mounting(mounting).tolist())
    frozen = (type(mounting) is tuple and len(mounting) == 3
              and all(type(r) is tuple and len(r) == 3 and all(type(x) is float for x in r) for r in mounting))
    if frozen and len(_MOUNTINGS) < 64:
        _MOUNTINGS[id(mounting)] = (mounting, rows)
    return rows


def check_sub_lon(sub_lon) -> float:
    """``earth_point``'s check of ``sub_lon``: a finite real scalar."""
    v = _real(sub_lon, "earth_point sub_lon")
    if not (-_INF < v < _INF):
        raise ModelInputError("sub_lon must be finite", where="earth_point")
    return v


def earth_point(los, sub_lon: float = 0.0, mounting=None) -> tuple[float, float]:
    """``bench.model.earth_point`` of one line of sight (mirror frame, any length):
    geodetic ``(lat, lon)`` radians, NaN where it misses the Earth (or has no direction)."""
    s = _vector(los, "earth_point los")
    return _earth_point(s, check_sub_lon(sub_lon), mounting_rows(mounting))


def _earth_point(s, sub_lon: float, M) -> tuple[float, float]:
    """earth._block for one vector; ``sub_lon`` and the rows ``M`` already checked."""
    sx, sy, sz = _scaled(s)
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = M
    east = sx * m00 + sy * m01 + sz * m02
    north = sx * m10 + sy * m11 + sz * m12
    nadir = sx * m20 + sy * m21 + sz * m22
    dx, dy, dz = -nadir, east, north
    r = GEO_RADIUS
    kz = dz * _K_AB
    kz2 = kz * kz
    qa = dx * dx + dy * dy + kz2
    qb = r * dx
    disc = _AA * qa - _RR * (dy * dy + kz2)
    if not (disc >= 0 and qb < 0):
        return math.nan, math.nan
    q = -(qb - math.sqrt(disc))
    t = _QC / q
    px = r + t * dx
    py = t * dy
    pz = t * dz
    lon = math.atan2(py, px) + sub_lon
    lon = (lon + math.pi) % _TWO_PI - math.pi
    lat = math.atan2(pz, _BA2 * _hypot(px, py))
    return lat, lon
