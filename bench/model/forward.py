"""The forward model's result: lines of sight of mechanical poses, and everything derived
from them (``Forward``; conventions docs/architecture.md §3). ``los`` is computed when the
result is made, in ``CHUNK``-sized chunks (:mod:`bench.model._blocks`), from the mirror's
normal; every other attribute derives from ``los`` alone."""
from __future__ import annotations

from functools import cached_property

import numpy as np

from bench.model import _accel, _blocks
from bench.model._blocks import Chunks, finish
from bench.model.errors import ModelInputError as InputError

# -s_y at or below this is grazing incidence (trace at infinity) or looking away from
# the target; the inverse treats such targets as unreachable. Per dtype, since float32
# resolves s_y to ~1e-7 only.
GRAZING_EPS = {np.dtype(np.float64): 1e-12, np.dtype(np.float32): 1e-6}


def _sx(nx, ny, nz, out, tmp):
    """s_x = 1 - 2 n_x² written as (n_y - n_x)(n_y + n_x) + n_z² (|n| = 1): near the rest
    pose n_x ≈ n_y and the difference is exact, so small E/W angles keep their relative
    precision instead of an absolute 1e-16 floor."""
    np.subtract(ny, nx, out=out)
    np.add(ny, nx, out=tmp)
    out *= tmp
    np.multiply(nz, nz, out=tmp)
    out += tmp


def compute_los(mirror, c, out=None):
    """Unit lines of sight for the chunked inputs ``c`` (beta, alpha) into ``out`` (..., 3)."""
    if out is None:
        out = np.empty(c.shape + (3,), c.dtype)
    elif not isinstance(out, np.ndarray) or out.shape != c.shape + (3,) or out.dtype != c.dtype:
        raise InputError(f"out must be an array of shape {c.shape + (3,)} and dtype {c.dtype}",
                         where="Mirror.forward_los")
    elif not out.flags.c_contiguous:
        raise InputError("out must be C-contiguous", where="Mirror.forward_los")
    flat = out.reshape(-1, 3)
    b, a = c.flat
    k = _accel.kernels(c.size, c.dtype)
    if k is not None:  # big float64 arrays: one compiled pass, straight into out
        k.forward_los(b, a, mirror._K, flat)
        return out
    cb, sb, ca, sa, nx, ny, nz, t1, t2 = c.buffers(9)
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

    def __init__(self, mirror, beta, alpha, dtype):  # mirror: a bench.model.mirror.Mirror
        self.mirror = mirror
        self.dtype = np.dtype(dtype)
        if self.dtype not in GRAZING_EPS:
            raise InputError(f"dtype must be float64 or float32, got {self.dtype}", where="Mirror.forward")
        c = Chunks([beta, alpha], self.dtype, where="Mirror.forward", names=("beta", "alpha"))
        self.shape = c.shape
        self._size = c.size
        los = compute_los(mirror, c)
        los.flags.writeable = False
        self.__dict__["los"] = los

    los: np.ndarray  # unit lines of sight s = e1 - 2 n n_x, shape (..., 3), read-only

    def _s_chunks(self, nspare):
        """Yield (i, j, sx, nsy, sz, spare...) with nsy = -s_y, from los."""
        flat = self.los.reshape(-1, 3)
        m = max(1, min(self._size, _blocks.CHUNK))
        nsy, *spare = [np.empty(m, self.dtype) for _ in range(1 + nspare)]
        for i in range(0, self._size, _blocks.CHUNK):
            j = min(i + _blocks.CHUNK, self._size)
            k = j - i
            np.negative(flat[i:j, 1], out=nsy[:k])
            yield (i, j, flat[i:j, 0], nsy[:k], flat[i:j, 2], *[x[:k] for x in spare])

    def _out(self, out):
        r = finish(out, self.shape)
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
