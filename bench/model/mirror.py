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
The kernels: :mod:`bench.model.forward` (``Forward``, the lines of sight),
:mod:`bench.model.inverse` (the closed-form inverse), :mod:`bench.model._blocks` (the chunks).
float64 arrays of ``_accel.MIN_POINTS`` (4096) points or more take the single-pass numba kernels
of :mod:`bench.model._kernels` instead, imported lazily (:mod:`bench.model._accel`): the same
operations in the same order, the numpy path's bits (tests/model/test_kernels.py).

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

import numpy as np

from bench.model.errors import ModelInputError as InputError
from bench.model.errors import real_array, real_scalar
from bench.model._blocks import Chunks
from bench.model.forward import GRAZING_EPS, Forward, compute_los
from bench.model.inverse import inverse as _inverse

_SQ2 = math.sqrt(0.5)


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
    def forward(self, beta, alpha, *, dtype=np.float64) -> Forward:
        """Optical result of mechanical angles ``beta``, ``alpha`` (radians, broadcastable);
        its attributes are computed on first read and cached."""
        return Forward(self, beta, alpha, dtype)

    def forward_los(self, beta, alpha, out=None, *, dtype=np.float64) -> np.ndarray:
        """Unit lines of sight, shape ``(..., 3)``, for ``beta``, ``alpha`` (radians); the
        fast path (writes into ``out`` if given)."""
        dtype = np.dtype(dtype)
        if dtype not in GRAZING_EPS:
            raise InputError(f"dtype must be float64 or float32, got {dtype}", where="Mirror.forward_los")
        return compute_los(self, Chunks([beta, alpha], dtype, where="Mirror.forward_los",
                                          names=("beta", "alpha")), out)

    def normal(self, beta, alpha) -> np.ndarray:
        """Mirror normal ``n = C n0``, shape ``(..., 3)``, float64 (not chunked; scalars take
        a pure-Python path, a few µs, for per-reading use such as the fake truth sensor)."""
        beta, alpha = real_array(beta, "Mirror.normal beta"), real_array(alpha, "Mirror.normal alpha")
        if beta.ndim == 0 and alpha.ndim == 0:
            bs, as_ = float(beta), float(alpha)
            fs = (1.0, math.cos(bs), math.sin(bs))
            gs = (1.0, math.cos(as_), math.sin(as_))
            K = self._K_list
            return np.array([sum(fs[i] * (K[k][i][0] + gs[1] * K[k][i][1] + gs[2] * K[k][i][2])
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


