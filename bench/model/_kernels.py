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

from bench.model.atan import AT, ATAN_HI, ATAN_LO, B0, B1, B2, B3, HUGE, TINY

_jit = njit(cache=True, fastmath=False, nogil=True, error_model="numpy")
_jit_inline = njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")

# indices of the inverse's parameter vector (built by bench.model._accel.inverse_params)
(P_EPS, P_GTOL, P_NTOL2, P_HALF_PI, P_SIDE, P_CXX, P_CX, P_CY, P_CYC, P_CZ1, P_CZ3, P_Z2C,
 P_K1, P_K2, P_K3, P_K4, P_XA0C, P_XRC, P_MW, P_YBCOEF, P_YBC, P_B0, P_A0, P_NB, P_NA,
 P_WRAP1, P_WRAP2, P_A, P_LEN) = range(29)
# rows of the inverse's scratch (W_LEN, CHUNK)
(W_E, W_S, W_CE, W_SN, W_CN, W_SE, W_YBP, W_XBP, W_YAP, W_XAP, W_YBM, W_XBM, W_YAM, W_XAM,
 W_MX, W_MY, W_MZ, W_BAD, W_QB, W_QA, W_LB, W_CAND, W_BO, W_AO, W_YB, W_XB, W_YA, W_XA,
 W_DEC, W_LEN) = range(30)
CHUNK = 128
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


@_jit_inline
def _term_v(out, c0, c1, c2, fb, ca, sa):
    """:func:`_term` without branches (every candidate computed, one selected: the same value
    for the same coefficients), so that a loop around it vectorises."""
    h1 = ca * c1
    h12 = h1 + sa * c2
    h2 = sa * c2
    h = h12 if (c1 != 0.0) & (c2 != 0.0) else (h1 if c1 != 0.0 else h2)
    h = h + c0 if c0 != 0.0 else h
    full = out + h * fb
    const = out + fb * c0
    zero12 = (c1 == 0.0) & (c2 == 0.0)
    return out if zero12 & (c0 == 0.0) else (const if zero12 else full)


@_jit_inline
def _comp_v(k, cb, sb, ca, sa):
    """:func:`_comp` of :func:`_term_v`."""
    out = _term_v(0.0, k[0], k[1], k[2], 1.0, ca, sa)
    out = _term_v(out, k[3], k[4], k[5], cb, ca, sa)
    return _term_v(out, k[6], k[7], k[8], sb, ca, sa)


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


(AT0, AT1, AT2, AT3, AT4, AT5, AT6, AT7, AT8, AT9, AT10) = AT
HI0, HI1, HI2, HI3 = ATAN_HI
LO0, LO1, LO2, LO3 = ATAN_LO
HALF_PI_FULL = ATAN_HI[3] + ATAN_LO[3]


@_jit_inline
def atan(x):
    """:func:`bench.model.atan.atan` per point, every range's candidate computed and one
    selected (no branches: a loop over it vectorises); the same operations, the same bits."""
    ax = abs(x)
    # the reduced argument (2|x| - 1)/(2 + |x|), (|x| - 1)/(|x| + 1), (|x| - 1.5)/(1 + 1.5|x|)
    # or -1/|x|: its numerator and denominator selected first, one division
    num = 2.0 * ax - 1.0 if ax < B1 else (ax - 1.0 if ax < B2 else (ax - 1.5 if ax < B3 else -1.0))
    den = 2.0 + ax if ax < B1 else (ax + 1.0 if ax < B2 else (1.0 + 1.5 * ax if ax < B3 else ax))
    t = ax if ax < B0 else num / den
    hi = HI0 if ax < B1 else (HI1 if ax < B2 else (HI2 if ax < B3 else HI3))
    lo = LO0 if ax < B1 else (LO1 if ax < B2 else (LO2 if ax < B3 else LO3))
    z = t * t
    w = z * z
    s1 = z * (AT0 + w * (AT2 + w * (AT4 + w * (AT6 + w * (AT8 + w * AT10)))))
    s2 = w * (AT1 + w * (AT3 + w * (AT5 + w * (AT7 + w * AT9))))
    r = t - t * (s1 + s2) if ax < B0 else hi - ((t * (s1 + s2) - lo) - t)
    r = ax if ax < TINY else r
    r = HALF_PI_FULL if ax >= HUGE else r
    r = math.copysign(r, x)
    return x if x != x else r


@_jit
def angle(Y, X):
    """atan2(Y, X), as atan(Y / X) where X > 0 (half atan2's cost in libm, as accurate there);
    atan2 elsewhere: :func:`bench.model.inverse._angle`, per point."""
    if X > 0.0:
        q = Y / X
        if q == q:  # (±inf / inf has no quotient: atan2's π/4)
            return atan(q)
    return math.atan2(Y, X)


_QUARTER_PI2 = 2.4674  # below (π/2)² = 2.46740110...


@_jit_inline
def _far_bound(X):
    """A lower bound of atan2(Y, X)² for any Y: (π/2)² (shaded below it) where X < 0, where
    |atan2| > π/2; else 0 (no division: a branch whose X >= 0 only makes the bound weaker,
    and the full comparison decides)."""
    return _QUARTER_PI2 if X < 0.0 else 0.0


@_jit_inline
def _bad_normal(kx, ky, kz, Yb, Xb, Ya, Xa, mx, my, mz, ntol2, bad):
    """The check: the normal of the pose chosen, from its (Y, X) pairs (no trigonometry),
    must be the target's n* (mx, my, mz) within ``ntol2``; True when it is not, or ``bad``."""
    t = 1.0 / math.sqrt(Yb * Yb + Xb * Xb)
    Yb = Yb * t
    Xb = Xb * t
    t = 1.0 / math.sqrt(Ya * Ya + Xa * Xa)
    Ya = Ya * t
    Xa = Xa * t
    cx = _comp_v(kx, Xb, Yb, Xa, Ya) - mx
    cy = _comp_v(ky, Xb, Yb, Xa, Ya) - my
    cz = _comp_v(kz, Xb, Yb, Xa, Ya) - mz
    r2 = cx * cx + cy * cy
    r2 = r2 + cz * cz
    return bad | (not (r2 <= ntol2))


@_jit
def inverse(ew, ns, near_b, near_a, p, f, Q, a, aQ, K0, beta, alpha, mask):
    """Closed-form inverse of the flat float64 targets into ``beta``, ``alpha`` (NaN where
    unreachable) and, when ``f[F_MASK]``, ``mask`` (reachable); ``near_b``/``near_a`` are read
    when ``f[F_NEAR] == 2`` (per-point preferred poses). The targets go CHUNK at a time
    through a scratch of (W_LEN, CHUNK) float64 (30 KiB, within L1; allocated here, its
    fixed strides let the compiler see that its rows never overlap) in five passes: the
    libm sines and cosines in a loop of their own, the arithmetic after them in loops the
    compiler vectorises (no calls, no index arithmetic on the inputs and outputs: chunk
    views; the arctangents are :func:`atan`'s), the rare full comparison in a scalar loop;
    the same operations in the same order per point as the numpy path."""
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
    W = np.empty((W_LEN, CHUNK))
    n = ew.shape[0]
    for i0 in range(0, n, CHUNK):
        m = min(CHUNK, n - i0)
        ewc, nsc = ew[i0:i0 + m], ns[i0:i0 + m]
        # 1: the sines and cosines (libm; nothing else in the loop)
        for j in range(m):
            e = ewc[j]
            s = nsc[j]
            W[W_E, j] = e
            W[W_S, j] = s
            W[W_CE, j] = math.cos(e)
            W[W_SN, j] = math.sin(s)
            W[W_CN, j] = math.cos(s)
            W[W_SE, j] = math.sin(e)
        # 2: the target's normal n* and both branches' (Y, X) pairs, and which branch is the
        # candidate for the nearest zero (arithmetic only: vectorised)
        for j in range(m):
            e = W[W_E, j]
            s = W[W_S, j]
            ce = W[W_CE, j]
            sn = W[W_SN, j]
            cn = W[W_CN, j]
            my = ce * cn
            mz = ce * sn
            se = mz * mz
            N = math.sqrt(cn * cn + se)
            mx = W[W_SE, j] * cn
            mx = mx + N
            se = se + my * my
            mx = se / mx
            t = my / N
            bad = not ((t > eps) & (abs(e) < half_pi) & (abs(s) < half_pi))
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
            bad = bad | (z2 < -gtol)
            z2 = z2 if ((z2 > 0.0) | (z2 != z2)) else 0.0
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
            W[W_YBP, j] = Ybp
            W[W_XBP, j] = Xbp
            W[W_YAP, j] = Yap
            W[W_XAP, j] = Xap
            W[W_YBM, j] = Ybm
            W[W_XBM, j] = Xbm
            W[W_YAM, j] = Yam
            W[W_XAM, j] = Xam
            W[W_MX, j] = mx
            W[W_MY, j] = my
            W[W_MZ, j] = mz
            W[W_BAD, j] = 1.0 if bad else 0.0
            # nearest zero without index offsets (the common call): when one branch's angles
            # are both within ±90° (X > 0: atan of the quotients) and their squares sum below
            # a lower bound of the other branch's (pass 3), that branch is the one the full
            # comparison would choose, and the other's two arctangents are not needed
            cm = plain & (Xbm > 0.0) & (Xam > 0.0)
            cp = plain & (Xbp > 0.0) & (Xap > 0.0)
            lbp = _far_bound(Xbp) + _far_bound(Xap)
            lbm = _far_bound(Xbm) + _far_bound(Xam)
            W[W_QB, j] = (Ybm if cm else Ybp) / (Xbm if cm else Xbp)
            W[W_QA, j] = (Yam if cm else Yap) / (Xam if cm else Xap)
            W[W_LB, j] = lbp if cm else (lbm if cp else -1.0)
            W[W_CAND, j] = 1.0 if cm else 0.0
        # 3: the candidate's two arctangents; it is the answer where its squared angles are
        # below the bound: its pairs for the check (vectorised); elsewhere the full
        # comparison (rare: scalar)
        for j in range(m):
            bo = atan(W[W_QB, j])
            ao = atan(W[W_QA, j])
            W[W_BO, j] = bo
            W[W_AO, j] = ao
            dec = bo * bo + ao * ao < W[W_LB, j]
            W[W_DEC, j] = 1.0 if dec else 0.0
            isml = W[W_CAND, j] != 0.0
            W[W_YB, j] = W[W_YBM, j] if isml else W[W_YBP, j]
            W[W_XB, j] = W[W_XBM, j] if isml else W[W_XBP, j]
            W[W_YA, j] = W[W_YAM, j] if isml else W[W_YAP, j]
            W[W_XA, j] = W[W_XAM, j] if isml else W[W_XAP, j]
        for j in range(m):
            if W[W_DEC, j] != 0.0:
                continue
            i = i0 + j
            Ybp, Xbp, Yap, Xap = W[W_YBP, j], W[W_XBP, j], W[W_YAP, j], W[W_XAP, j]
            Ybm, Xbm, Yam, Xam = W[W_YBM, j], W[W_XBM, j], W[W_YAM, j], W[W_XAM, j]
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
            W[W_BO, j] = bo
            W[W_AO, j] = ao
            W[W_YB, j] = Yb
            W[W_XB, j] = Xb
            W[W_YA, j] = Ya
            W[W_XA, j] = Xa
        # 4: the check: the normal of the pose chosen, from its (Y, X) pairs (no
        # trigonometry), must be n* (vectorised); NaN where it is not or the target is bad
        for j in range(m):
            bad = _bad_normal(kx, ky, kz, W[W_YB, j], W[W_XB, j], W[W_YA, j], W[W_XA, j],
                              W[W_MX, j], W[W_MY, j], W[W_MZ, j], ntol2, W[W_BAD, j] != 0.0)
            W[W_BAD, j] = 1.0 if bad else 0.0
            W[W_BO, j] = np.nan if bad else W[W_BO, j]
            W[W_AO, j] = np.nan if bad else W[W_AO, j]
        # 5: the answers out (a copy: the pass above touches the scratch only, so that the
        # compiler need not check it against the outputs for overlap)
        bc, ac = beta[i0:i0 + m], alpha[i0:i0 + m]
        for j in range(m):
            bc[j] = W[W_BO, j]
            ac[j] = W[W_AO, j]
        if want_mask:
            mc = mask[i0:i0 + m]
            for j in range(m):
                mc[j] = W[W_BAD, j] == 0.0
