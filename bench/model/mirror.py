"""The two-axis scan mirror: forward (mechanical -> optical) and closed-form inverse.

Conventions are docs/architecture.md §3, to the letter: object-side optical axis ``x``, target plane
``y = -1``, rest normal ``n0``, ``C = R_Q(β) · R_a(α)`` with ``a`` the mirror-fixed inner
axis, ``n = C n0``, ``P = I - 2 n nᵀ``, line of sight ``s = P e1 = e1 - 2 n n_x``.

Speed: per-point work runs in cache-sized chunks (``CHUNK`` elements) with preallocated
buffers and ``out=`` ufunc calls; sin and cos are taken once per input array; the only
arrays the size of the input are the outputs. The normal is a bilinear form in
``(1, cos β, sin β) x (1, cos α, sin α)`` whose 27 coefficients are fixed per mirror
(index offsets folded in); zero coefficients are skipped, so the ideal modes cost less.
``Forward`` computes ``los`` when it is made and derives everything else from ``los`` alone:
a snapshot, the same bits whatever order its attributes are read in, and it keeps no input.
The inverse checks the normal of every pose it returns (see ``Mirror.inverse``).

float32: pass ``dtype=np.float32`` to compute in float32 throughout (embedded controllers).
Largest error against float64 seen over β, α in ±20° (four samples of 10^6 random points
plus the corners; planar, y45, x45 and a misaligned general gimbal; tests/model/test_float32.py
asserts bounds of 1e-6 rad forward and inverse, 2e-6 rad round trip): line of sight 3.9e-7 rad,
ew 4.5e-7, ns 2.9e-7, rotation 5.2e-7; inverse β, α 6.7e-7 rad against the float64 inverse of
the same float32 target; round trip (float32 inverse, float64 forward) 1.3e-6 rad. That is 0.1-0.3
arcsec, below the 8-16 µrad mirror increments of real imagers, but ~10^8 times the float64
error (1e-15 rad): do not calibrate in it.
"""
from __future__ import annotations

import math
from functools import cached_property

import numpy as np

from bench.model.errors import ModelInputError as InputError
from bench.model.errors import UnreachableError, real_array, real_scalar

CHUNK = 16384  # elements per chunk: the inverse's ~30 float64 buffers (4 MB) stay near L2; 8-64 K measured within 10%

# -s_y at or below this is grazing incidence (trace at infinity) or looking away from
# the target; the inverse treats such targets as unreachable. Per dtype, since float32
# resolves s_y to ~1e-7 only.
GRAZING_EPS = {np.dtype(np.float64): 1e-12, np.dtype(np.float32): 1e-6}
# gamma^2 of subproblem 2 below -tol means no real solution; in [-tol, 0) it is clamped
# (the reach boundary is a fold: an error of tol in gamma^2 is sqrt(tol) in angle).
_GAMMA_TOL = {np.dtype(np.float64): 64 * 2.0**-52, np.dtype(np.float32): 64 * 2.0**-23}
# |n(pose) - n*| above this flags the target: the pose found would point elsewhere. The line of
# sight moves by at most 4|dn|: 2e-10 rad (float64), 2e-5 rad (float32) at most off.
_NORMAL_TOL = {np.dtype(np.float64): 5e-11, np.dtype(np.float32): 5e-6}
_SMALL = 4  # chunks of at most this many points check their poses with Python floats

_SQ2 = math.sqrt(0.5)
_HALF_PI = math.pi / 2  # rounds below π/2: cos(_HALF_PI) = 6e-17 > 0


def _unit(v, what: str) -> np.ndarray:
    v = real_array(v, f"Mirror {what}").astype(np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise InputError(f"must be a finite 3-vector, got {v.tolist()!r}", where=f"Mirror {what}")
    n = float(np.linalg.norm(v))
    if n == 0.0:
        raise InputError("must not be the zero vector", where=f"Mirror {what}")
    return v / n


def tilt_basis(u) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal ``(p, q)`` perpendicular to unit ``u``: ``p = unit(u × e)``, ``q = u × p``,
    ``e`` the frame axis least aligned with ``u`` (first of x, y, z on ties).

    For the ideal axes: z -> (y, -x), x -> (z, -y), y -> (-z, -x), (-1, 1, 0)/√2 -> ((1, 1, 0)/√2, -z).
    """
    u = _unit(u, "axis")
    e = np.zeros(3)
    e[int(np.argmin(np.abs(u)))] = 1.0
    p = np.cross(u, e)
    p /= np.linalg.norm(p)
    return p, np.cross(u, p)


def tilt(u, t) -> np.ndarray:
    """Unit vector ``u`` tilted by the small rotation ``t = (a, b)`` (radians): rotated by
    ``|t|`` towards ``a·p + b·q`` with ``(p, q) = tilt_basis(u)``; exact for any size."""
    u = _unit(u, "axis")
    t = real_array(t, "tilt t")
    if t.shape != (2,) or not np.all(np.isfinite(t)):
        raise InputError(f"must be a finite pair (a, b) of radians, got {t.tolist()!r}", where="tilt t")
    a, b = (float(x) for x in t)
    ang = math.hypot(a, b)
    if ang == 0.0:
        return u
    p, q = tilt_basis(u)
    d = (a * p + b * q) / ang
    return u * math.cos(ang) + d * math.sin(ang)


class Mirror:
    """A two-axis scan mirror (gimbal): outer axis ``Q`` (β, N/S), mirror-fixed inner axis
    (α, E/W; at rest ``inner_axis``), rest normal; unit vectors, normalised here.

    ``beta0``/``alpha0`` are index (zero) offsets in radians: the mirror sits at mechanical
    ``β + beta0``, ``α + alpha0`` when commanded ``β``, ``α``. Parallel axes, or a rest
    normal perpendicular to the object axis x (grazing at rest), raise ``InputError``.
    """

    def __init__(self, outer_axis, inner_axis=(0.0, 0.0, 1.0), rest_normal=(1.0, 1.0, 0.0), *,
                 beta0: float = 0.0, alpha0: float = 0.0, name: str = "general"):
        Q = _unit(outer_axis, "outer_axis")
        a = _unit(inner_axis, "inner_axis")
        n0 = _unit(rest_normal, "rest_normal")
        for v in (Q, a, n0):
            v.flags.writeable = False  # the coefficients below are derived from them once
        self._Q, self._a, self._n0 = Q, a, n0
        self._beta0 = real_scalar(beta0, "Mirror beta0")
        self._alpha0 = real_scalar(alpha0, "Mirror alpha0")
        if not (math.isfinite(self._beta0) and math.isfinite(self._alpha0)):
            raise InputError("index offsets must be finite", where="Mirror beta0/alpha0")
        self._name = str(name)
        aq = np.cross(a, Q)
        if float(aq @ aq) < 1e-12:
            raise InputError("outer and inner axes are parallel: the gimbal has one axis only",
                             where="Mirror outer_axis/inner_axis")
        if abs(n0[0]) < 1e-9:
            raise InputError("rest normal is perpendicular to the object axis x (grazing at rest)",
                             where="Mirror rest_normal")
        self._build()

    # read-only: a Mirror is immutable (its model coefficients are built once); use
    # perturbed() or the constructor for a different geometry
    outer_axis = property(lambda self: self._Q, doc="unit outer axis Q (β)")
    inner_axis = property(lambda self: self._a, doc="unit inner axis at rest (α)")
    rest_normal = property(lambda self: self._n0, doc="unit mirror normal at rest n0")
    beta0 = property(lambda self: self._beta0, doc="β index offset (radians)")
    alpha0 = property(lambda self: self._alpha0, doc="α index offset (radians)")
    name = property(lambda self: self._name, doc="planar, y45, x45 or general")

    # -- construction ------------------------------------------------------------------
    @classmethod
    def planar(cls) -> "Mirror":
        """The paper's swinging plane mirror (2.1): Q = (-√2/2, √2/2, 0)."""
        return cls((-_SQ2, _SQ2, 0.0), (0.0, 0.0, 1.0), (1.0, 1.0, 0.0), name="planar")

    @classmethod
    def y45(cls) -> "Mirror":
        """The paper's 45° mirror swung about y (2.2.1): Q = (0, 1, 0)."""
        return cls((0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 1.0, 0.0), name="y45")

    @classmethod
    def x45(cls) -> "Mirror":
        """The paper's 45° mirror swung about x (2.2.2): Q = (1, 0, 0)."""
        return cls((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (1.0, 1.0, 0.0), name="x45")

    @classmethod
    def named(cls, name: str) -> "Mirror":
        """``planar``, ``y45`` or ``x45``; anything else raises ``InputError``."""
        makers = {"planar": cls.planar, "y45": cls.y45, "x45": cls.x45}
        if name not in makers:
            raise InputError(f"unknown mirror {name!r} (choose from planar, y45, x45)", where="mirror")
        return makers[name]()

    def perturbed(self, *, outer_tilt=(0.0, 0.0), inner_tilt=(0.0, 0.0), normal_tilt=(0.0, 0.0),
                  beta0: float = 0.0, alpha0: float = 0.0) -> "Mirror":
        """A general Mirror with small misalignments (radians) added to this one.

        ``*_tilt = (a, b)`` tilts that unit vector by ``tilt(u, (a, b))`` (rotation of
        ``hypot(a, b)`` towards ``a·p + b·q``, ``(p, q) = tilt_basis(u)`` of the *unperturbed*
        vector); ``beta0``/``alpha0`` are added to the index offsets. Note: the normal tilt
        along the inner-axis rotation direction is equivalent to ``alpha0`` (calibration
        must not fit both).
        """
        return Mirror(tilt(self.outer_axis, outer_tilt), tilt(self.inner_axis, inner_tilt),
                      tilt(self.rest_normal, normal_tilt),
                      beta0=self.beta0 + real_scalar(beta0, "Mirror.perturbed beta0"),
                      alpha0=self.alpha0 + real_scalar(alpha0, "Mirror.perturbed alpha0"), name="general")

    def __repr__(self) -> str:
        if self.name != "general":
            return f"Mirror.{self.name}()"
        f = lambda v: "(" + ", ".join(f"{x:.12g}" for x in v) + ")"  # noqa: E731
        return (f"Mirror({f(self.outer_axis)}, {f(self.inner_axis)}, {f(self.rest_normal)}, "
                f"beta0={self.beta0:.12g}, alpha0={self.alpha0:.12g})")

    def _build(self) -> None:
        Q, a, n0 = self.outer_axis, self.inner_axis, self.rest_normal
        # n1(α) = R_a(α) n0 = u0 + cos α u1 + sin α u2
        u0 = a * float(a @ n0)
        u = [u0, n0 - u0, np.cross(a, n0)]
        # n = R_Q(β) n1 = L0 n1 + cos β L1 n1 + sin β L2 n1
        QQ = np.outer(Q, Q)
        Qx = np.array([[0, -Q[2], Q[1]], [Q[2], 0, -Q[0]], [-Q[1], Q[0], 0]])
        L = [QQ, np.eye(3) - QQ, Qx]
        K = np.empty((3, 3, 3))  # K[k, i, j]: component k, beta term i, alpha term j
        for i in range(3):
            for j in range(3):
                K[:, i, j] = L[i] @ u[j]

        # index offsets: (1, cos(x+x0), sin(x+x0)) = T(x0) (1, cos x, sin x)
        def T(x0):
            c, s = math.cos(x0), math.sin(x0)
            return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])

        K0 = K.copy()
        K0[np.abs(K0) < 1e-15] = 0.0
        self._K0 = K0  # without the index offsets: the inverse checks its true angles with it
        self._K0_list = K0.tolist()
        K = np.einsum("kij,ia,jb->kab", K, T(self.beta0), T(self.alpha0))
        K[np.abs(K) < 1e-15] = 0.0  # exact zeros of the ideal modes (rounding of √2/2 products)
        self._K = K
        self._K_list = K.tolist()
        # inverse constants (subproblem 2 on R_Q(β) R_a(α) n0 = n*)
        self._w = float(a @ Q)
        self._A = float(a @ n0)
        self._aQ = np.cross(a, Q)
        # the reflecting side: n* is taken with the sign of n0 · e1
        self._side = 1.0 if n0[0] > 0 else -1.0

    # -- forward -----------------------------------------------------------------------
    def forward(self, beta, alpha, *, dtype=np.float64) -> "Forward":
        """Optical result of mechanical angles ``beta``, ``alpha`` (radians, broadcastable);
        its attributes are computed on first read and cached."""
        return Forward(self, beta, alpha, dtype)

    def forward_los(self, beta, alpha, out=None, *, dtype=np.float64) -> np.ndarray:
        """Unit lines of sight, shape ``(..., 3)``, for ``beta``, ``alpha`` (radians); the
        fast path (writes into ``out`` if given)."""
        dtype = np.dtype(dtype)
        if dtype not in GRAZING_EPS:
            raise InputError(f"dtype must be float64 or float32, got {dtype}", where="Mirror.forward_los")
        return _compute_los(self, _Chunks([beta, alpha], dtype, where="Mirror.forward_los",
                                          names=("beta", "alpha")), out)

    def normal(self, beta, alpha) -> np.ndarray:
        """Mirror normal ``n = C n0``, shape ``(..., 3)``, float64 (not chunked; scalars take
        a pure-Python path, a few µs, for per-reading use such as the fake truth sensor)."""
        beta, alpha = real_array(beta, "Mirror.normal beta"), real_array(alpha, "Mirror.normal alpha")
        if beta.ndim == 0 and alpha.ndim == 0:
            b, a = float(beta), float(alpha)
            f = (1.0, math.cos(b), math.sin(b))
            g = (1.0, math.cos(a), math.sin(a))
            K = self._K_list
            return np.array([sum(f[i] * (K[k][i][0] + g[1] * K[k][i][1] + g[2] * K[k][i][2])
                                 for i in range(3)) for k in range(3)])
        b, a = np.broadcast_arrays(beta.astype(np.float64, copy=False), alpha.astype(np.float64, copy=False))
        f = np.stack([np.ones_like(b), np.cos(b), np.sin(b)], -1)
        g = np.stack([np.ones_like(a), np.cos(a), np.sin(a)], -1)
        return np.einsum("kij,...i,...j->...k", self._K, f, g)

    def _normal_chunk(self, cb, sb, ca, sa, nx, ny, nz, tmp, tmp2, K=None):
        """n = Σ f_i(β) g_j(α) K[:, i, j] into nx, ny, nz (chunk buffers), skipping zeros."""
        K = self._K if K is None else K
        typ = nx.dtype.type
        for k, out in enumerate((nx, ny, nz)):
            out[...] = 0
            for i, fb in enumerate((None, cb, sb)):
                c0, c1, c2 = K[k, i]
                if c0 == 0.0 and c1 == 0.0 and c2 == 0.0:
                    continue
                if c1 == 0.0 and c2 == 0.0:  # h is a constant
                    if fb is None:
                        out += typ(c0)
                    else:
                        np.multiply(fb, typ(c0), out=tmp)
                        out += tmp
                    continue
                # h = c0 + c1 cos α + c2 sin α
                h = tmp
                if c1 != 0.0:
                    np.multiply(ca, typ(c1), out=h)
                    if c2 != 0.0:
                        np.multiply(sa, typ(c2), out=tmp2)
                        h += tmp2
                else:
                    np.multiply(sa, typ(c2), out=h)
                if c0 != 0.0:
                    h += typ(c0)
                if fb is not None:
                    h *= fb
                out += h

    # -- inverse -----------------------------------------------------------------------
    def inverse(self, ew, ns, near=None, *, return_mask: bool = False, dtype=np.float64):
        """Mechanical ``(beta, alpha)`` (radians) pointing the line of sight at optical angles
        ``ew``, ``ns`` (radians, broadcastable); closed form (Paden–Kahan subproblem 2).

        Of the two solutions, the one nearest zero, or nearest ``near=(beta0, alpha0)`` (a
        previous pose, finite, broadcastable): least ``Δβ² + Δα²``, differences wrapped to [-π, π]. Unreachable
        targets: no real solution; ``-s_y`` at or below the grazing limit; |ew| or |ns| of 90° or
        more (no line of sight towards the target plane has those angles: 150°, 150° would give
        the pose for -30°, -30°); or a pose whose normal, checked against the one the target
        needs, is more than 5e-11 off in float64 (5e-6 in float32), so that its line of sight
        would be more than 2e-10 rad (2e-5) from the target (seen near grazing, up to 0.04 rad
        on x45, before the check). A scalar target raises ``UnreachableError`` naming it in
        degrees; arrays get NaN there. With ``return_mask=True`` returns ``(beta, alpha, reachable)``.
        Real numbers only: complex, strings and the like raise ``ModelInputError``.
        """
        return _inverse(self, ew, ns, near, return_mask, np.dtype(dtype))


# ---------------------------------------------------------------------------------------
class _Chunks:
    """Flattened broadcast inputs and per-chunk buffers for one call."""

    def __init__(self, arrays, dtype, where="Mirror", names=None):
        names = names or [f"argument {k}" for k in range(len(arrays))]
        arrays = [real_array(x, f"{where} {nm}") for x, nm in zip(arrays, names)]
        try:
            self.shape = np.broadcast_shapes(*(x.shape for x in arrays))
        except ValueError:
            raise InputError("shapes " + ", ".join(f"{nm} {x.shape}" for nm, x in zip(names, arrays))
                             + " do not broadcast", where=where) from None
        self.size = int(np.prod(self.shape, dtype=np.int64))
        self.dtype = dtype
        flat = []
        for x in arrays:
            if x.shape == self.shape:
                flat.append(np.ascontiguousarray(x, dtype=dtype).reshape(-1))
            else:
                flat.append(np.ascontiguousarray(np.broadcast_to(x.astype(dtype, copy=False), self.shape)).reshape(-1))
        self.flat = flat
        self.m = max(1, min(self.size, CHUNK))

    def buffers(self, k):
        return [np.empty(self.m, self.dtype) for _ in range(k)]

    def ranges(self):
        for i in range(0, self.size, CHUNK):
            j = min(i + CHUNK, self.size)
            yield i, j


def _finish(arr, shape):
    """Reshape a flat output to ``shape`` (a 0-d result becomes a numpy scalar)."""
    arr = arr.reshape(shape)
    return arr[()] if shape == () else arr


def _sx(nx, ny, nz, out, tmp):
    """s_x = 1 - 2 n_x² written as (n_y - n_x)(n_y + n_x) + n_z² (|n| = 1): near the rest
    pose n_x ≈ n_y and the difference is exact, so small E/W angles keep their relative
    precision instead of an absolute 1e-16 floor."""
    np.subtract(ny, nx, out=out)
    np.add(ny, nx, out=tmp)
    out *= tmp
    np.multiply(nz, nz, out=tmp)
    out += tmp


def _compute_los(mirror, c, out=None):
    """Unit lines of sight for the chunked inputs ``c`` (beta, alpha) into ``out`` (..., 3)."""
    if out is None:
        out = np.empty(c.shape + (3,), c.dtype)
    elif not isinstance(out, np.ndarray) or out.shape != c.shape + (3,) or out.dtype != c.dtype:
        raise InputError(f"out must be an array of shape {c.shape + (3,)} and dtype {c.dtype}",
                         where="Mirror.forward_los")
    elif not out.flags.c_contiguous:
        raise InputError("out must be C-contiguous", where="Mirror.forward_los")
    flat = out.reshape(-1, 3)
    cb, sb, ca, sa, nx, ny, nz, t1, t2 = c.buffers(9)
    b, a = c.flat
    for i, j in c.ranges():
        m = j - i
        v = [x[:m] for x in (cb, sb, ca, sa, nx, ny, nz, t1, t2)]
        np.cos(b[i:j], out=v[0])
        np.sin(b[i:j], out=v[1])
        np.cos(a[i:j], out=v[2])
        np.sin(a[i:j], out=v[3])
        mirror._normal_chunk(*v)
        nx, ny, nz, t = v[4], v[5], v[6], v[7]
        _sx(nx, ny, nz, flat[i:j, 0], t)
        np.multiply(nx, -2, out=t)  # -2 n_x
        np.multiply(t, ny, out=flat[i:j, 1])
        np.multiply(t, nz, out=flat[i:j, 2])
    return out


class Forward:
    """Forward model for arrays ``beta``, ``alpha``: a snapshot. Attributes (radians or
    target-plane units, shape of the broadcast inputs): ``los`` (..., 3), ``trace_x``,
    ``trace_z``, ``ew``, ``ns``, ``rotation``, ``grazing`` (bool: -s_y <= GRAZING_EPS or NaN
    input; there the trace is ±inf, or NaN when the LOS points away from the target) and
    ``valid`` (= ~grazing). ``ew`` and ``ns`` keep their atan2 definitions everywhere: where
    -s_y <= 0 at least one of them is ±90° or beyond, a pair that names no target-plane
    direction and that ``inverse`` and ``los_from_scan_angles`` refuse; NaN where the angle has
    no definition (s_x = s_y = 0 for ew, s_z = s_y = 0 for ns: atan2(0, 0) would say 0).

    ``los`` is computed when the result is made; every other attribute is derived from it
    alone (on first read, then cached), so values do not depend on the order attributes are
    read in, and later edits of the caller's ``beta``/``alpha`` arrays change nothing (they
    are not kept). All arrays returned are read-only."""

    def __init__(self, mirror: Mirror, beta, alpha, dtype):
        self.mirror = mirror
        self.dtype = np.dtype(dtype)
        if self.dtype not in GRAZING_EPS:
            raise InputError(f"dtype must be float64 or float32, got {self.dtype}", where="Mirror.forward")
        c = _Chunks([beta, alpha], self.dtype, where="Mirror.forward", names=("beta", "alpha"))
        self.shape = c.shape
        self._size = c.size
        los = _compute_los(mirror, c)
        los.flags.writeable = False
        self.__dict__["los"] = los

    los: np.ndarray  # unit lines of sight s = e1 - 2 n n_x, shape (..., 3), read-only

    def _s_chunks(self, nspare):
        """Yield (i, j, sx, nsy, sz, spare...) with nsy = -s_y, from los."""
        flat = self.los.reshape(-1, 3)
        m = max(1, min(self._size, CHUNK))
        nsy, *spare = [np.empty(m, self.dtype) for _ in range(1 + nspare)]
        for i in range(0, self._size, CHUNK):
            j = min(i + CHUNK, self._size)
            k = j - i
            np.negative(flat[i:j, 1], out=nsy[:k])
            yield (i, j, flat[i:j, 0], nsy[:k], flat[i:j, 2], *[x[:k] for x in spare])

    def _out(self, out):
        r = _finish(out, self.shape)
        if isinstance(r, np.ndarray):
            r.flags.writeable = False
        return r

    def _angles(self, which):
        out = np.empty(self._size, self.dtype)
        for i, j, sx, nsy, sz in self._s_chunks(0):
            o = out[i:j]
            np.arctan2(sx if which == "ew" else sz, nsy, out=o)
            num = sx if which == "ew" else sz
            undefined = (num == 0) & (nsy == 0)
            if undefined.any():  # atan2(0, 0) = 0 would name a direction
                o[undefined] = np.nan
        return self._out(out)

    @cached_property
    def ew(self):
        """E/W optical angle ``atan2(s_x, -s_y)`` (radians); NaN where s_x = s_y = 0."""
        return self._angles("ew")

    @cached_property
    def ns(self):
        """N/S optical angle ``atan2(s_z, -s_y)`` (radians); NaN where s_z = s_y = 0."""
        return self._angles("ns")

    def _trace(self, which):
        out = np.empty(self._size, self.dtype)
        eps = GRAZING_EPS[self.dtype]
        with np.errstate(divide="ignore", invalid="ignore"):
            for i, j, sx, nsy, sz in self._s_chunks(0):
                num = sx if which == "x" else sz
                o = out[i:j]
                np.divide(num, nsy, out=o)
                bad = ~(nsy > eps)
                if bad.any():  # grazing: ±inf; behind the target plane (or NaN input): NaN
                    o[bad] = np.where(nsy[bad] >= 0, np.copysign(np.inf, num[bad]), np.nan)
        return self._out(out)

    @cached_property
    def trace_x(self):
        """Trace on the target plane y = -1: ``s_x / (-s_y)``; ±inf grazing, NaN behind."""
        return self._trace("x")

    @cached_property
    def trace_z(self):
        """Trace on the target plane y = -1: ``s_z / (-s_y)``; ±inf grazing, NaN behind."""
        return self._trace("z")

    @cached_property
    def grazing(self):
        """True where the trace is not a point of the target plane: -s_y <= GRAZING_EPS
        (grazing incidence, or looking away from the target) or a NaN input."""
        out = np.empty(self._size, bool)
        eps = GRAZING_EPS[self.dtype]
        for i, j, sx, nsy, sz in self._s_chunks(0):
            np.greater(nsy, eps, out=out[i:j])
        np.logical_not(out, out=out)
        return self._out(out)

    @property
    def valid(self):
        """~grazing: the trace lies on the target plane."""
        return ~self.grazing

    @cached_property
    def rotation(self):
        """Image rotation δ = atan2(v_z, -v_x), ``v = P (0, 1, 0)`` (radians), from ``los``:
        n ∝ e1 - s, so v_z ∝ -s_y s_z and -v_x ∝ -(1 - s_x) s_y, with 1 - s_x taken as
        (s_y² + s_z²)/(1 + s_x) where s_x > 0 (no cancellation near s = e1)."""
        out = np.empty(self._size, self.dtype)
        with np.errstate(divide="ignore", invalid="ignore"):
            for i, j, sx, nsy, sz, t, u in self._s_chunks(2):
                np.multiply(nsy, nsy, out=t)
                np.multiply(sz, sz, out=u)
                t += u
                np.add(1, sx, out=u)
                t /= u                          # (s_y² + s_z²)/(1 + s_x)
                np.subtract(1, sx, out=u)
                np.copyto(t, u, where=~(sx > 0))  # s_x <= 0: 1 - s_x >= 1 directly
                t *= nsy
                np.multiply(sz, nsy, out=u)
                np.arctan2(u, t, out=out[i:j])
        return self._out(out)


# Inverse kernel helpers. Intermediate quantities are arrays (chunk buffers) or Python
# floats when a mirror constant makes them constant (the ideal modes have w = A = 0), so the
# ideal modes skip the terms that vanish. A helper may return one of its inputs (an alias):
# results are only ever written into fresh buffers, never in place into an alias.
def _lin(out, tmp, const, *pairs):
    """const + Σ coef·arr (arr an array or float), skipping zero coefficients."""
    const = float(const)
    acc = None
    for coef, arr in pairs:
        if coef == 0.0:
            continue
        if not isinstance(arr, np.ndarray):
            const += coef * arr
            continue
        if acc is None:
            if coef == 1.0 and const == 0.0:
                acc = arr  # alias; copied below if anything else is added
                continue
            np.multiply(arr, out.dtype.type(coef), out=out)
            acc = out
            continue
        if acc is not out:
            np.copyto(out, acc)
            acc = out
        if coef == 1.0:
            out += arr
        elif coef == -1.0:
            out -= arr
        else:
            np.multiply(arr, out.dtype.type(coef), out=tmp)
            out += tmp
    if acc is None:
        return const
    if const != 0.0:
        if acc is not out:
            np.add(acc, out.dtype.type(const), out=out)
            return out
        out += out.dtype.type(const)
    return acc


def _prod(out, a, b):
    """a·b for arrays or floats (float if both are)."""
    fa, fb = not isinstance(a, np.ndarray), not isinstance(b, np.ndarray)
    if fa and fb:
        return float(a) * float(b)
    if fa or fb:
        arr, c = (b, a) if fa else (a, b)
        if c == 0.0:
            return 0.0
        if c == 1.0:
            return arr
        np.multiply(arr, out.dtype.type(c), out=out)
        return out
    np.multiply(a, b, out=out)
    return out


def _wrap(x):
    """Wrap angles in place to [-π, π] (small offsets only move them by less than 2π)."""
    x -= np.rint(x * (0.5 / math.pi)) * (2 * math.pi)


def _inverse(mir: Mirror, ew, ns, near, return_mask, dtype):
    if dtype not in GRAZING_EPS:
        raise InputError(f"dtype must be float64 or float32, got {dtype}", where="Mirror.inverse")
    ew = real_array(ew, "Mirror.inverse ew")
    ns = real_array(ns, "Mirror.inverse ns")
    if near is not None:
        try:
            nb_, na_ = near
        except (TypeError, ValueError):
            raise InputError("near must be a pair (beta, alpha)", where="Mirror.inverse near") from None
        near = (real_array(nb_, "Mirror.inverse near beta"), real_array(na_, "Mirror.inverse near alpha"))
    scalar = ew.ndim == 0 and ns.ndim == 0 and (near is None or near[0].ndim + near[1].ndim == 0)
    if scalar:
        e, n = float(ew), float(ns)
        if not (math.isfinite(e) and math.isfinite(n)):
            raise InputError(f"target ew={e!r}, ns={n!r} (radians) is not finite", where="Mirror.inverse")
    arrays = [ew, ns]
    near_arr = near is not None and bool(near[0].ndim or near[1].ndim)
    if near_arr:
        arrays += [near[0], near[1]]
        if not (np.all(np.isfinite(near[0])) and np.all(np.isfinite(near[1]))):
            # a NaN distance would silently pick the (+) branch, whatever is nearest
            raise InputError("near pose array holds non-finite values", where="Mirror.inverse")
    c = _Chunks(arrays, dtype, where="Mirror.inverse", names=("ew", "ns", "near beta", "near alpha"))
    typ = dtype.type
    eps = GRAZING_EPS[dtype]
    gtol = _GAMMA_TOL[dtype]
    ntol2 = _NORMAL_TOL[dtype] ** 2
    Q, a, aQ, n0 = mir.outer_axis, mir.inner_axis, mir._aQ, mir.rest_normal
    w, A = mir._w, mir._A
    iw = 1.0 / (1.0 - w * w)
    u2 = np.cross(a, n0)
    k1, k2, k3, k4 = float(Q @ u2), float(aQ @ u2), float(Q @ n0), float(aQ @ n0)
    side = mir._side
    b0, a0 = mir.beta0, mir.alpha0
    if near is not None and not near_arr:
        nb, na = float(near[0]), float(near[1])
        if not (math.isfinite(nb) and math.isfinite(na)):
            raise InputError(f"near pose {near!r} is not finite", where="Mirror.inverse")
    else:
        nb = na = 0.0

    beta = np.empty(c.size, dtype)
    alpha = np.empty(c.size, dtype)
    mask = np.empty(c.size, bool) if (return_mask or scalar) else None
    names = ("se ce sn cn N mx my mz t B Pa R x y z u1 u2 u3 ya0 yaz xa0 xaz yb0 ybz xb0 xbz "
             "bm am d1 d2 Ybp Xbp Yap Xap Ybm Xbm Yam Xam").split()
    bufs = dict(zip(names, c.buffers(len(names))))
    bad_buf = np.empty(c.m, bool)
    sel_buf = np.empty(c.m, bool)
    ew_f, ns_f = c.flat[0], c.flat[1]
    with np.errstate(invalid="ignore", divide="ignore"):
        for i, j in c.ranges():
            m = j - i
            v = {k: b[:m] for k, b in bufs.items()}
            t = v["t"]
            bad, sel = bad_buf[:m], sel_buf[:m]
            se, ce, sn, cn = v["se"], v["ce"], v["sn"], v["cn"]
            np.cos(ew_f[i:j], out=ce)
            np.sin(ns_f[i:j], out=sn)
            np.cos(ns_f[i:j], out=cn)
            # target LOS S ∝ (sin ew cos ns, -cos ew cos ns, cos ew sin ns), |S| = N
            N, mx, my, mz = v["N"], v["mx"], v["my"], v["mz"]
            np.multiply(ce, cn, out=my)            # -S_y
            np.multiply(ce, sn, out=mz)            # S_z
            np.multiply(mz, mz, out=se)            # (sin ew no longer needed once S_x is made)
            np.multiply(cn, cn, out=N)
            N += se
            np.sqrt(N, out=N)
            # n* = (N - S_x, -S_y, -S_z) / sqrt(2 N (N - S_x)), on the reflecting side, with
            # N - S_x = (S_y² + S_z²) / (N + S_x): no cancellation as ew -> 90°
            np.multiply(np.sin(ew_f[i:j], out=t), cn, out=mx)   # S_x
            mx += N
            np.multiply(my, my, out=t)
            se += t
            np.divide(se, mx, out=mx)
            # reachable only in front of the target plane (NaN inputs fail this too), and only
            # for |ew|, |ns| < 90°: beyond, (sin ew cos ns, ...) is the LOS of another target
            # (150°, 150° is that of -30°, -30°), and no line of sight has those angles
            np.divide(my, N, out=t)
            np.greater(t, eps, out=bad)
            np.abs(ew_f[i:j], out=t)
            bad &= t < typ(_HALF_PI)
            np.abs(ns_f[i:j], out=t)
            bad &= t < typ(_HALF_PI)
            np.logical_not(bad, out=bad)
            np.negative(mz, out=mz)
            np.multiply(N, mx, out=t)
            t *= 2
            np.sqrt(t, out=t)
            np.divide(side, t, out=t)
            mx *= t
            my *= t
            mz *= t
            # B = Q·n*, Pa = a·n*, R = (a×Q)·n*
            B = _lin(v["B"], t, 0.0, (Q[0], mx), (Q[1], my), (Q[2], mz))
            Pa = _lin(v["Pa"], t, 0.0, (a[0], mx), (a[1], my), (a[2], mz))
            R = _lin(v["R"], t, 0.0, (aQ[0], mx), (aQ[1], my), (aQ[2], mz))
            # c = x a + y Q ± z (a×Q) with a·c = A, Q·c = B (Paden–Kahan subproblem 2)
            x = _lin(v["x"], t, A * iw, (-w * iw, B))
            y = _lin(v["y"], t, -w * A * iw, (iw, B))
            x2 = _prod(v["u1"], x, x)
            y2 = _prod(v["u2"], y, y)
            xy = _prod(v["u3"], x, y) if w != 0.0 else 0.0
            z2 = _lin(v["z"], t, iw, (-iw, x2), (-iw, y2), (-2.0 * w * iw, xy))
            if not isinstance(z2, np.ndarray):
                v["z"][...] = z2
                z2 = v["z"]
            elif z2 is not v["z"]:
                np.copyto(v["z"], z2)
                z2 = v["z"]
            bad |= z2 < -gtol
            np.maximum(z2, 0, out=z2)
            z = np.sqrt(z2, out=z2)
            # α: Y = c·(a×n0), X = n0·c - A²;  β: Y = n*·(Q×c), X = c·n* - B²
            ya0 = _prod(v["ya0"], y, k1)
            yaz = _prod(v["yaz"], z, k2)
            xa0 = _lin(v["xa0"], t, -A * A, (A, x), (k3, y))
            xaz = _prod(v["xaz"], z, k4)
            yb0 = _prod(v["yb0"], x, R)
            yb0 = _lin(v["u1"], t, 0.0, (-1.0, yb0))
            ybz = _prod(v["ybz"], z, _lin(v["u2"], t, 0.0, (1.0, Pa), (-w, B)))
            # X_β0 = x Pa + y B - B² = x Pa + B (y - B), y - B = (iw - 1) B - w A iw: exactly 0
            # for the ideal modes (no work), and no cancellation for the others
            y_b = _lin(v["d2"], t, -w * A * iw, (iw - 1.0, B))
            xb0 = _lin(v["xb0"], t, 0.0, (1.0, _prod(v["u3"], x, Pa)), (1.0, _prod(v["d1"], B, y_b)))
            xbz = _prod(v["xbz"], z, R)
            # both branches: (+) into the outputs, (-) into bm, am
            bp, ap, bm, am = beta[i:j], alpha[i:j], v["bm"], v["am"]
            for op, bo, ao, sfx in ((np.add, bp, ap, "p"), (np.subtract, bm, am, "m")):
                Yb, Xb, Ya, Xa = (v[k + sfx] for k in ("Yb", "Xb", "Ya", "Xa"))
                op(yb0, ybz, out=Yb); op(xb0, xbz, out=Xb)
                np.arctan2(Yb, Xb, out=bo)
                op(ya0, yaz, out=Ya); op(xa0, xaz, out=Xa)
                np.arctan2(Ya, Xa, out=ao)
                if b0 != 0.0:  # mechanical = true - index offset
                    bo -= typ(b0)
                    _wrap(bo)
                if a0 != 0.0:
                    ao -= typ(a0)
                    _wrap(ao)
            # nearest branch to the preferred pose, Euclidean in wrapped angle differences
            d1, d2 = v["d1"], v["d2"]
            for bo, ao, d in ((bp, ap, d1), (bm, am, d2)):
                if near_arr:
                    np.subtract(bo, c.flat[2][i:j], out=d); _wrap(d)
                    np.subtract(ao, c.flat[3][i:j], out=t); _wrap(t)
                elif nb or na:
                    np.subtract(bo, typ(nb), out=d); _wrap(d)
                    np.subtract(ao, typ(na), out=t); _wrap(t)
                else:
                    np.multiply(bo, bo, out=d); np.multiply(ao, ao, out=t)
                    d += t
                    continue
                d *= d
                t *= t
                d += t
            np.less(d2, d1, out=sel)
            np.copyto(bp, bm, where=sel)
            np.copyto(ap, am, where=sel)
            # check: the normal of the pose chosen (true angles, from the (Y, X) pairs: no
            # trigonometry) must be n*. Near the reach fold or at large angles from the axis the
            # closed form can lose accuracy (up to 0.04 rad of LOS seen near grazing on x45):
            # such a pose would point elsewhere, so it is flagged, not answered.
            if m <= _SMALL:  # a few points (the planner's per-target calls): plain floats
                K0 = mir._K0_list
                for q in range(m):
                    if bad[q]:
                        continue
                    tb, ta = float(bp[q]) + b0, float(ap[q]) + a0
                    f3 = (1.0, math.cos(tb), math.sin(tb))
                    g3 = (1.0, math.cos(ta), math.sin(ta))
                    r2 = 0.0
                    for comp, target in enumerate((mx, my, mz)):
                        nk = sum(f3[ii] * g3[jj] * K0[comp][ii][jj] for ii in range(3) for jj in range(3))
                        r2 += (nk - float(target[q])) ** 2
                    if not r2 <= ntol2:
                        bad[q] = True
                if bad.any():
                    bp[bad] = np.nan
                    ap[bad] = np.nan
                if mask is not None:
                    np.logical_not(bad, out=mask[i:j])
                continue
            Yb, Xb, Ya, Xa = v["Ybp"], v["Xbp"], v["Yap"], v["Xap"]
            t1_ = v["se"]
            for k, w_ in (("Yb", Yb), ("Xb", Xb), ("Ya", Ya), ("Xa", Xa)):
                np.copyto(w_, v[k + "m"], where=sel)
            for Y, X in ((Yb, Xb), (Ya, Xa)):  # Y, X are O(1): no overflow, so sqrt, not hypot
                np.multiply(Y, Y, out=t)
                np.multiply(X, X, out=t1_)
                t += t1_
                np.sqrt(t, out=t)
                np.divide(1, t, out=t)
                Y *= t
                X *= t
            cx, cy, cz, t1, t2 = v["se"], v["ce"], v["sn"], v["cn"], v["N"]
            mir._normal_chunk(Xb, Yb, Xa, Ya, cx, cy, cz, t1, t2, K=mir._K0)
            cx -= mx; cy -= my; cz -= mz
            cx *= cx; cy *= cy; cz *= cz
            cx += cy; cx += cz
            bad |= ~(cx <= typ(ntol2))
            if bad.any():
                bp[bad] = np.nan
                ap[bad] = np.nan
            if mask is not None:
                np.logical_not(bad, out=mask[i:j])
    if scalar:
        if not mask[0] and not (abs(e) < _HALF_PI and abs(n) < _HALF_PI):
            raise UnreachableError(
                f"target ew={math.degrees(e):.6g}°, ns={math.degrees(n):.6g}° is out of reach of the {mir.name} "
                f"mirror: no line of sight towards the target plane has these angles (|ew| and |ns| must be "
                f"below 90°)", where="Mirror.inverse")
        if not mask[0]:
            raise UnreachableError(
                f"target ew={math.degrees(e):.6g}°, ns={math.degrees(n):.6g}° is out of reach of the "
                f"{mir.name} mirror", where="Mirror.inverse")
        out = (beta[0].item(), alpha[0].item()) if dtype == np.float64 else (beta[0], alpha[0])
        return out + (True,) if return_mask else out
    b_, a_ = _finish(beta, c.shape), _finish(alpha, c.shape)
    if return_mask:
        return b_, a_, _finish(mask, c.shape)
    return b_, a_
