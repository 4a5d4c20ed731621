"""Single-pass numba kernels of the mirror's forward and inverse (float64, one core).

Imported only by :mod:`bench.model._accel`, lazily, for arrays of at least
``_accel.MIN_POINTS`` points: small calls and the CLI never import numba. Each kernel is the
numpy path of :mod:`bench.model.forward` / :mod:`bench.model.inverse` written per point, with
the same operations in the same order (the same zero coefficients skipped, the same
constants folded in Python first, numpy's ``maximum`` and ``rint`` semantics), so the results
are the numpy path's bits wherever ``math.sin``/``math.cos`` (libm, called here) give what
``np.sin``/``np.cos`` give; tests/model/test_kernels.py measures that. ``fastmath=False``: no
reassociation, no fused multiply-add. Compiled on first use and cached in ``__pycache__``.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

_jit = njit(cache=True, fastmath=False, nogil=True, error_model="numpy")

# indices of the inverse's parameter vector (built by bench.model._accel.inverse_params)
(P_EPS, P_GTOL, P_NTOL2, P_HALF_PI, P_SIDE, P_CXX, P_CX, P_CY, P_CYC, P_CZ1, P_CZ3, P_Z2C,
 P_K1, P_K2, P_K3, P_K4, P_XA0C, P_XRC, P_MW, P_YBCOEF, P_YBC, P_B0, P_A0, P_NB, P_NA,
 P_WRAP1, P_WRAP2, P_A, P_LEN) = range(29)
# indices of its flags
(F_XARR, F_XYARR, F_XA0X, F_XA0Y, F_YB0, F_W, F_YBARR, F_P1, F_P2, F_NEAR, F_MASK, F_LEN) = range(12)


@_jit
def _term(out, c0, c1, c2, fb, ca, sa):
    """out + (c0 + c1 cos α + c2 sin α)·fb as Mirror._normal_chunk adds one β term (zero
    coefficients skipped; fb = 1.0 for the constant term: x·1.0 is x, bit for bit)."""
    if c0 == 0.0 and c1 == 0.0 and c2 == 0.0:
        return out
    if c1 == 0.0 and c2 == 0.0:
        return out + fb * c0
    if c1 != 0.0:
        h = ca * c1
        if c2 != 0.0:
            h = h + sa * c2
    else:
        h = sa * c2
    if c0 != 0.0:
        h = h + c0
    return out + h * fb


@_jit
def _comp(k, cb, sb, ca, sa):
    """One component of the normal Σ f_i(β) g_j(α) K[c, i, j]; k = K[c] as a 9-tuple (loop
    invariant scalars: no reloads, branches the same for every point)."""
    out = _term(0.0, k[0], k[1], k[2], 1.0, ca, sa)
    out = _term(out, k[3], k[4], k[5], cb, ca, sa)
    return _term(out, k[6], k[7], k[8], sb, ca, sa)


@_jit
def _rows(K):
    """K (3, 3, 3) as three 9-tuples, one per component."""
    return ((K[0, 0, 0], K[0, 0, 1], K[0, 0, 2], K[0, 1, 0], K[0, 1, 1], K[0, 1, 2], K[0, 2, 0], K[0, 2, 1], K[0, 2, 2]),
            (K[1, 0, 0], K[1, 0, 1], K[1, 0, 2], K[1, 1, 0], K[1, 1, 1], K[1, 1, 2], K[1, 2, 0], K[1, 2, 1], K[1, 2, 2]),
            (K[2, 0, 0], K[2, 0, 1], K[2, 0, 2], K[2, 1, 0], K[2, 1, 1], K[2, 1, 2], K[2, 2, 0], K[2, 2, 1], K[2, 2, 2]))


@_jit
def forward_los(beta, alpha, K, out):
    """Unit lines of sight of the flat float64 ``beta``, ``alpha`` into ``out`` (n, 3)."""
    kx, ky, kz = _rows(K)
    for i in range(beta.shape[0]):
        b = beta[i]
        a = alpha[i]
        cb = math.cos(b)
        sb = math.sin(b)
        ca = math.cos(a)
        sa = math.sin(a)
        nx = _comp(kx, cb, sb, ca, sa)
        ny = _comp(ky, cb, sb, ca, sa)
        nz = _comp(kz, cb, sb, ca, sa)
        out[i, 0] = (ny - nx) * (ny + nx) + nz * nz  # forward._sx
        t = nx * -2.0
        out[i, 1] = t * ny
        out[i, 2] = t * nz


@_jit
def _lin3(c0, v0, c1, v1, c2, v2):
    """c0 v0 + c1 v1 + c2 v2 as inverse._lin adds it (zero coefficients skipped)."""
    acc = 0.0
    have = False
    if c0 != 0.0:
        acc = v0 * c0
        have = True
    if c1 != 0.0:
        acc = acc + v1 * c1 if have else v1 * c1
        have = True
    if c2 != 0.0:
        acc = acc + v2 * c2 if have else v2 * c2
    return acc


@_jit
def _rint(x):
    """np.rint (round half to even, the sign kept) without numpy's ufunc machinery (its
    typing costs a second of JIT): adding and taking away 1.5·2^52 rounds to an integer in
    the current (nearest-even) mode; from 2^51 on every float64 is an integer already."""
    if not abs(x) < 2251799813685248.0:  # 2^51; NaN and ±inf too
        return x
    return math.copysign((x + 6755399441055744.0) - 6755399441055744.0, x)


@_jit
def _wrap(x, c1, c2):
    """inverse._wrap of one angle: x - rint(x / 2π) 2π (c1 = 0.5/π, c2 = 2π)."""
    return x - _rint(x * c1) * c2


@_jit
def angle(Y, X):
    """atan2(Y, X), as atan(Y / X) where X > 0 (half atan2's cost in libm, as accurate there);
    atan2 elsewhere: :func:`bench.model.inverse._angle`, per point."""
    if X > 0.0:
        q = Y / X
        if q == q:  # (±inf / inf has no quotient: atan2's π/4)
            return math.atan(q)
    return math.atan2(Y, X)


_QUARTER_PI2 = 2.4674  # below (π/2)² = 2.46740110...


@_jit
def _far_bound(Y, X):
    """A lower bound of atan2(Y, X)² (0 for NaN): at least (π/2)² where X < 0, else
    sin² = Y²/(X² + Y²) <= θ² for |θ| <= π/2, shaded by 1e-9 against rounding."""
    if X < 0.0:
        return _QUARTER_PI2
    r = X * X + Y * Y
    if not r > 0.0:
        return 0.0
    return (Y * Y / r) * (1.0 - 1e-9)


@_jit
def _bad_normal(kx, ky, kz, Yb, Xb, Ya, Xa, mx, my, mz, ntol2, bad):
    """The check: the normal of the pose chosen, from its (Y, X) pairs (no trigonometry),
    must be the target's n* (mx, my, mz) within ``ntol2``; True when it is not, or ``bad``."""
    t = 1.0 / math.sqrt(Yb * Yb + Xb * Xb)
    Yb = Yb * t
    Xb = Xb * t
    t = 1.0 / math.sqrt(Ya * Ya + Xa * Xa)
    Ya = Ya * t
    Xa = Xa * t
    cx = _comp(kx, Xb, Yb, Xa, Ya) - mx
    cy = _comp(ky, Xb, Yb, Xa, Ya) - my
    cz = _comp(kz, Xb, Yb, Xa, Ya) - mz
    r2 = cx * cx + cy * cy
    r2 = r2 + cz * cz
    return bad or not (r2 <= ntol2)


@_jit
def _put(i, bo, ao, bad, beta, alpha, mask, want_mask):
    """Point i's answer: (bo, ao), or NaN where ``bad``; the mask when asked for."""
    if bad:
        bo = np.nan
        ao = np.nan
    beta[i] = bo
    alpha[i] = ao
    if want_mask:
        mask[i] = not bad


@_jit
def inverse(ew, ns, near_b, near_a, p, f, Q, a, aQ, K0, beta, alpha, mask):
    """Closed-form inverse of the flat float64 targets into ``beta``, ``alpha`` (NaN where
    unreachable) and, when ``f[F_MASK]``, ``mask`` (reachable); ``near_b``/``near_a`` are read
    when ``f[F_NEAR] == 2`` (per-point preferred poses)."""
    eps, gtol, ntol2, half_pi, side = p[P_EPS], p[P_GTOL], p[P_NTOL2], p[P_HALF_PI], p[P_SIDE]
    cxx, cx_, cy_, cyc, cz1, cz3, z2c = p[P_CXX], p[P_CX], p[P_CY], p[P_CYC], p[P_CZ1], p[P_CZ3], p[P_Z2C]
    k1, k2, k3, k4, xa0c, A = p[P_K1], p[P_K2], p[P_K3], p[P_K4], p[P_XA0C], p[P_A]
    xrc, mw, ybcoef, ybc, b0, a0 = p[P_XRC], p[P_MW], p[P_YBCOEF], p[P_YBC], p[P_B0], p[P_A0]
    q0, q1, q2, a_0, a_1, a_2, r0, r1, r2_ = Q[0], Q[1], Q[2], a[0], a[1], a[2], aQ[0], aQ[1], aQ[2]
    x_arr, xy_arr, xa0x, xa0y = f[F_XARR] != 0, f[F_XYARR] != 0, f[F_XA0X] != 0, f[F_XA0Y] != 0
    yb0_mode, w_on, yb_arr, m1, m2 = f[F_YB0], f[F_W] != 0, f[F_YBARR] != 0, f[F_P1], f[F_P2]
    near, want_mask = f[F_NEAR], f[F_MASK] != 0
    nb_, na_ = p[P_NB], p[P_NA]
    wrap1, wrap2 = p[P_WRAP1], p[P_WRAP2]
    kx, ky, kz = _rows(K0)
    plain = near == 0 and b0 == 0.0 and a0 == 0.0   # nearest zero, no index offsets
    for i in range(ew.shape[0]):
        e = ew[i]
        s = ns[i]
        ce = math.cos(e)
        sn = math.sin(s)
        cn = math.cos(s)
        my = ce * cn
        mz = ce * sn
        se = mz * mz
        N = math.sqrt(cn * cn + se)
        mx = math.sin(e) * cn
        mx = mx + N
        se = se + my * my
        mx = se / mx
        t = my / N
        bad = not (t > eps and abs(e) < half_pi and abs(s) < half_pi)
        mz = -mz
        t = N * mx
        t = t * 2.0
        t = side / math.sqrt(t)
        mx = mx * t
        my = my * t
        mz = mz * t
        B = _lin3(q0, mx, q1, my, q2, mz)
        Pa = _lin3(a_0, mx, a_1, my, a_2, mz)
        R = _lin3(r0, mx, r1, my, r2_, mz)
        # x = x_c + cxx B (an array only when w != 0), y = cy B + cyc
        x = B * cxx if x_arr else cx_
        if x_arr and cx_ != 0.0:
            x = x + cx_
        y = B * cy_
        if cyc != 0.0:
            y = y + cyc
        # z2 = iw - iw x2 - iw y2 - 2 w iw xy, the constant part folded first
        if x_arr:
            z2 = (x * x) * cz1
            z2 = z2 + (y * y) * cz1
        else:
            z2 = (y * y) * cz1
        if xy_arr:
            z2 = z2 + (x * y) * cz3
        if z2c != 0.0:
            z2 = z2 + z2c
        if z2 < -gtol:
            bad = True
        if not (z2 > 0.0 or z2 != z2):  # np.maximum(z2, 0): NaN kept, -0 and below -> +0
            z2 = 0.0
        z = math.sqrt(z2)
        ya0 = 0.0 if k1 == 0.0 else y * k1
        yaz = 0.0 if k2 == 0.0 else z * k2
        xa0 = 0.0
        have = False
        if xa0x:
            xa0 = x * A
            have = True
        if xa0y:
            xa0 = xa0 + y * k3 if have else y * k3
            have = True
        if not have:
            xa0 = xa0c
        elif xa0c != 0.0:
            xa0 = xa0 + xa0c
        xaz = 0.0 if k4 == 0.0 else z * k4
        mode = yb0_mode  # yb0 = -(x R): 0 -> the constant 0.0, 1 -> x an array, 2 -> x constant
        if mode == 0:
            yb0 = 0.0
        elif mode == 1:
            yb0 = -(x * R)
        else:
            yb0 = -(R * xrc)
        inner = Pa + B * mw if w_on else Pa
        ybz = z * inner
        if yb_arr:
            y_b = B * ybcoef
            if ybc != 0.0:
                y_b = y_b + ybc
        else:
            y_b = ybc
        m1 = m1  # P1 = x Pa: 0 -> 0.0 (a constant), 1 -> x Pa, 2 -> Pa x_c
        p1 = 0.0 if m1 == 0 else (x * Pa if m1 == 1 else Pa * cx_)
        m2 = m2  # P2 = B y_b: 0 -> 0.0, 1 -> B y_b (y_b an array), 2 -> B y_b_c
        p2 = 0.0 if m2 == 0 else B * y_b
        if m1 != 0 and m2 != 0:
            xb0 = p1 + p2
        elif m1 != 0:
            xb0 = p1
        else:
            xb0 = p2
        xbz = z * R
        Ybp = yb0 + ybz
        Xbp = xb0 + xbz
        Yap = ya0 + yaz
        Xap = xa0 + xaz
        Ybm = yb0 - ybz
        Xbm = xb0 - xbz
        Yam = ya0 - yaz
        Xam = xa0 - xaz
        # nearest zero without index offsets (the common call): when one branch's angles
        # are both within ±90° (X > 0: two cheap arctangents) and their squares sum below a
        # lower bound of the other branch's, that branch is the one the comparison below
        # would choose, and the other's two arctangents are not needed
        if plain and Xbm > 0.0 and Xam > 0.0:
            bo = math.atan(Ybm / Xbm)
            ao = math.atan(Yam / Xam)
            if bo * bo + ao * ao < _far_bound(Ybp, Xbp) + _far_bound(Yap, Xap):
                bad = _bad_normal(kx, ky, kz, Ybm, Xbm, Yam, Xam, mx, my, mz, ntol2, bad)
                _put(i, bo, ao, bad, beta, alpha, mask, want_mask)
                continue
        elif plain and Xbp > 0.0 and Xap > 0.0:
            bo = math.atan(Ybp / Xbp)
            ao = math.atan(Yap / Xap)
            if bo * bo + ao * ao < _far_bound(Ybm, Xbm) + _far_bound(Yam, Xam):
                bad = _bad_normal(kx, ky, kz, Ybp, Xbp, Yap, Xap, mx, my, mz, ntol2, bad)
                _put(i, bo, ao, bad, beta, alpha, mask, want_mask)
                continue
        bp = angle(Ybp, Xbp)
        ap = angle(Yap, Xap)
        bm = angle(Ybm, Xbm)
        am = angle(Yam, Xam)
        if b0 != 0.0:
            bp = _wrap(bp - b0, wrap1, wrap2)
            bm = _wrap(bm - b0, wrap1, wrap2)
        if a0 != 0.0:
            ap = _wrap(ap - a0, wrap1, wrap2)
            am = _wrap(am - a0, wrap1, wrap2)
        if near == 0:
            d1 = bp * bp + ap * ap
            d2 = bm * bm + am * am
        else:
            nb = near_b[i] if near == 2 else nb_
            na = near_a[i] if near == 2 else na_
            d = _wrap(bp - nb, wrap1, wrap2)
            u = _wrap(ap - na, wrap1, wrap2)
            d1 = d * d + u * u
            d = _wrap(bm - nb, wrap1, wrap2)
            u = _wrap(am - na, wrap1, wrap2)
            d2 = d * d + u * u
        if d2 < d1:
            bo, ao, Yb, Xb, Ya, Xa = bm, am, Ybm, Xbm, Yam, Xam
        else:
            bo, ao, Yb, Xb, Ya, Xa = bp, ap, Ybp, Xbp, Yap, Xap
        bad = _bad_normal(kx, ky, kz, Yb, Xb, Ya, Xa, mx, my, mz, ntol2, bad)
        _put(i, bo, ao, bad, beta, alpha, mask, want_mask)
