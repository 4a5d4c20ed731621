"""The arctangent both paths of the inverse use: fdlibm's algorithm, written here in numpy (and,
per point, in :mod:`bench.model._kernels`), so that the numpy path and the compiled kernel give
the same bits, and so that the kernel's loop over it vectorises (libm's ``atan`` is a call per
point, about 12 ns on this VM; this is a few ns in a vectorised loop).

Algorithm and coefficients: fdlibm ``s_atan.c`` (Sun Microsystems, 1993: "Developed at SunPro,
a Sun Microsystems, Inc. business. Permission to use, copy, modify, and distribute this
software is freely granted, provided that this notice is preserved."): the argument is reduced
to |t| < 7/16 by atan(x) = atan(c) + atan((x − c)/(1 + x c)) for c = 1/2, 1, 3/2 or ∞ (by the
range of |x|), and atan(t) = t − t·(s1 + s2) with an 11-term odd polynomial in t; error below
one ulp (tests/model/test_atan.py measures it against libm over the whole range).
"""
from __future__ import annotations

import numpy as np

# atan(1/2), atan(1), atan(3/2), atan(inf) = π/2, each as a high part and the rest
ATAN_HI = (4.63647609000806093515e-01, 7.85398163397448278999e-01, 9.82793723247329054082e-01,
           1.57079632679489655800e+00)
ATAN_LO = (2.26987774529616870924e-17, 3.06161699786838301793e-17, 1.39033110312309984516e-17,
           6.12323399573676603587e-17)
AT = (3.33333333333329318027e-01, -1.99999999998764832476e-01, 1.42857142725034663711e-01,
      -1.11111104054623557880e-01, 9.09088713343650656196e-02, -7.69187620504482999495e-02,
      6.66107313738753120669e-02, -5.83357013379057348645e-02, 4.97687799461593236017e-02,
      -3.65315727442169155270e-02, 1.62858201153657823623e-02)
# the ranges' bounds: 7/16, 11/16, 19/16, 39/16; below 2^-29 atan(x) is x, from 2^66 ±π/2
B0, B1, B2, B3 = 0.4375, 0.6875, 1.1875, 2.4375
TINY, HUGE = 2.0 ** -29, 2.0 ** 66


def atan(x: np.ndarray) -> np.ndarray:
    """Elementwise arctangent of a float array (NaN kept), as :func:`_kernels.atan` per point:
    the polynomial over every element in place, the reductions and the other ranges' form
    only where |x| >= 7/16 (in the inverse, nearly nowhere)."""
    x = np.asarray(x)
    typ = x.dtype.type
    with np.errstate(all="ignore"):
        ax = np.abs(x)
        t = ax.copy()
        far = np.nonzero(~(ax < B0))[0]          # (NaN too: its t stays NaN)
        if far.size:
            a = ax[far]
            k = np.searchsorted(np.array([B1, B2, B3], x.dtype), a, side="right")  # 0..3
            num = np.choose(k, [typ(2.0) * a - typ(1.0), a - typ(1.0), a - typ(1.5),
                                np.full_like(a, -1.0)])
            den = np.choose(k, [typ(2.0) + a, a + typ(1.0), typ(1.0) + typ(1.5) * a, a])
            t[far] = num / den
        z = t * t
        w = z * z
        s1 = AT[8] + w * AT[10]
        for c in (AT[6], AT[4], AT[2], AT[0]):
            s1 *= w
            s1 += c
        s1 *= z
        s2 = AT[7] + w * AT[9]
        for c in (AT[5], AT[3], AT[1]):
            s2 *= w
            s2 += c
        s2 *= w
        s1 += s2                                  # s1 + s2
        r = t * s1
        np.subtract(t, r, out=r)                  # t - t (s1 + s2)
        if far.size:
            hi = np.array(ATAN_HI, x.dtype)[k]
            lo = np.array(ATAN_LO, x.dtype)[k]
            tf = t[far]
            r[far] = hi - ((tf * s1[far] - lo) - tf)
        tiny = np.nonzero(ax < TINY)[0]
        r[tiny] = ax[tiny]
        r[ax >= HUGE] = typ(ATAN_HI[3] + ATAN_LO[3])
        np.copysign(r, x, out=r)
        nan = np.isnan(x)
        r[nan] = x[nan]
        return r
