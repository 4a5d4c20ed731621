"""The mirror's closed-form inverse (Paden–Kahan subproblem 2) as a chunked kernel: the
target's normal n*, both branches of (β, α), the one nearest zero or ``near``, and the check
that the pose chosen has the normal n* (``Mirror.inverse`` documents the contract). It reads
the constants :class:`bench.model.mirror.Mirror` folds per mirror (``_aQ``, ``_w``, ``_A``,
``_side``, ``_K0``)."""
from __future__ import annotations

import math

import numpy as np

from bench.model import _accel
from bench.model.atan import atan
from bench.model._blocks import Chunks, finish
from bench.model.errors import ModelInputError as InputError
from bench.model.errors import UnreachableError, real_array
from bench.model.forward import GRAZING_EPS

# gamma^2 of subproblem 2 below -tol means no real solution; in [-tol, 0) it is clamped
# (the reach boundary is a fold: an error of tol in gamma^2 is sqrt(tol) in angle).
_GAMMA_TOL = {np.dtype(np.float64): 64 * 2.0**-52, np.dtype(np.float32): 64 * 2.0**-23}
# |n(pose) - n*| above this flags the target: the pose found would point elsewhere. The line of
# sight moves by at most 4|dn|: 2e-10 rad (float64), 2e-5 rad (float32) at most off.
_NORMAL_TOL = {np.dtype(np.float64): 5e-11, np.dtype(np.float32): 5e-6}
_SMALL = 4  # chunks of at most this many points check their poses with Python floats

_HALF_PI = math.pi / 2  # rounds below π/2: cos(_HALF_PI) = 6e-17 > 0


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


def _angle(Y, X, out):
    """atan2(Y, X) into ``out``, as atan(Y / X) where X > 0 (the branch near zero, nearly
    always; :func:`bench.model.atan.atan`, fdlibm's, within an ulp: the quotient's half ulp,
    atan's condition number at most 1, so within an ulp or two of atan2); libm's atan2 elsewhere
    (X <= 0 or NaN, and Y / X NaN: ±inf / inf). The kernel (:func:`bench.model._kernels.angle`)
    takes the same two paths, so both give the same bits."""
    np.divide(Y, X, out=out)
    other = ~(X > 0) | np.isnan(out)   # (and where Y / X has no value: both infinite)
    out[...] = atan(out)
    if other.any():
        np.arctan2(Y, X, out=out, where=other)


def inverse(mir, ew, ns, near, return_mask, dtype):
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
    c = Chunks(arrays, dtype, where="Mirror.inverse", names=("ew", "ns", "near beta", "near alpha"))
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
    kern = None if scalar else _accel.kernels(c.size, dtype)
    bufs = dict(zip(names, c.buffers(len(names)))) if kern is None else {}
    bad_buf = np.empty(c.m if kern is None else 1, bool)
    sel_buf = np.empty(c.m if kern is None else 1, bool)
    ew_f, ns_f = c.flat[0], c.flat[1]
    if kern is not None:  # big float64 arrays: one compiled pass, the same arithmetic per point
        p, f, Qv, av, aQv = _accel.inverse_params(
            mir, eps=eps, gtol=gtol, ntol2=ntol2, near_mode=2 if near_arr else (1 if (nb or na) else 0),
            nb=nb, na=na, want_mask=mask is not None)
        near_b, near_a = (c.flat[2], c.flat[3]) if near_arr else (ew_f[:1], ew_f[:1])
        kern.inverse(ew_f, ns_f, near_b, near_a, p, f, Qv, av, aQv, mir._K0, beta, alpha,
                     mask if mask is not None else bad_buf[:1])
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for i, j in (() if kern is not None else c.ranges()):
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
                _angle(Yb, Xb, bo)
                op(ya0, yaz, out=Ya); op(xa0, xaz, out=Xa)
                _angle(Ya, Xa, ao)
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
    b_, a_ = finish(beta, c.shape), finish(alpha, c.shape)
    if return_mask:
        return b_, a_, finish(mask, c.shape)
    return b_, a_
