"""Which path runs the forward and the inverse: numpy, or the numba kernels of
:mod:`bench.model._kernels` for float64 arrays of at least ``MIN_POINTS`` points.

numba is imported here lazily, on the first call that is big enough, so small calls, the
scalar paths and the command line's start-up never pay its import (~0.5 s) nor its JIT.
Where numba cannot be imported (ImportError) the model runs on numpy and says so once, in one
warning line (``ModelKernelWarning``). ``numpy_only()`` forces the numpy path (the tests
compare the two; the benchmark times both); ``status()`` names the path a big call takes.
"""
from __future__ import annotations

import contextlib
import math
import warnings

import numpy as np

MIN_POINTS = 4096  # calls with fewer points stay numpy-only (no numba import, no JIT)

_state: dict = {"kernels": None, "error": None, "off": 0}


class ModelKernelWarning(RuntimeWarning):
    """numba could not be imported: the optics model runs on numpy (slower, same results)."""


class _Kernels:
    """The kernels, each compiled (or loaded from numba's cache) on its first call for one
    signature only, its inputs typed read-only: a writeable array converts to it, so read-only
    inputs (a ``Forward``'s angles, say) never cost a second JIT."""

    def __init__(self, mod):
        from numba import types
        f8, ro = types.float64, dict(layout="C", readonly=True)
        v, m3 = types.Array(f8, 1, **ro), types.Array(f8, 3, **ro)
        out1, out2 = types.Array(f8, 1, "C"), types.Array(f8, 2, "C")
        self._sigs = {
            "forward_los": (v, v, m3, out2),
            "inverse": (v, v, v, v, v, types.Array(types.int64, 1, **ro), v, v, v, m3, out1, out1,
                        types.Array(types.boolean, 1, "C")),
        }
        self._mod = mod
        self._ready: dict = {}

    def _get(self, name):
        d = self._ready.get(name)
        if d is None:
            d = getattr(self._mod, name)
            d.compile(self._sigs[name])
            d.disable_compile()  # calls convert to this signature or fail: never a silent re-JIT
            self._ready[name] = d
        return d

    def forward_los(self, *args):
        self._get("forward_los")(*args)

    def inverse(self, *args):
        self._get("inverse")(*args)


def _load():
    if _state["kernels"] is None and _state["error"] is None:
        try:
            from bench.model import _kernels
        except ImportError as exc:
            _state["error"] = f"{exc.__class__.__name__}: {exc}".splitlines()[0]
            # one line: no source line to show for this location
            warnings.warn_explicit(f"numba is not importable ({_state['error']}); the optics model "
                                   f"runs on numpy", ModelKernelWarning, "bench.model", 0)
        else:
            _state["kernels"] = _Kernels(_kernels)
    return _state["kernels"]


def kernels(size: int, dtype):
    """The kernels module for a call of ``size`` points of ``dtype``, or None (numpy path)."""
    if size < MIN_POINTS or _state["off"] or np.dtype(dtype) != np.float64:
        return None
    return _load()


@contextlib.contextmanager
def numpy_only():
    """Within this block every call takes the numpy path."""
    _state["off"] += 1
    try:
        yield
    finally:
        _state["off"] -= 1


def status() -> str:
    """'numba kernel (numba X)' or 'numpy (...why...)': the path of a big float64 call."""
    if _state["off"]:
        return "numpy (forced)"
    k = _load()
    if k is None:
        return f"numpy (numba not importable: {_state['error']})"
    import numba
    return f"numba kernel (numba {numba.__version__})"


def inverse_params(mir, *, eps, gtol, ntol2, near_mode, nb, na, want_mask):
    """The inverse kernel's parameter vector and flags: the constants inverse.py folds in
    Python, folded by the same expressions, and which of its intermediates are arrays."""
    from bench.model import _kernels as k  # only ever called once the kernels are loaded
    Q, a, aQ, n0 = mir.outer_axis, mir.inner_axis, mir._aQ, mir.rest_normal
    w, A = mir._w, mir._A
    iw = 1.0 / (1.0 - w * w)
    u2 = np.cross(a, n0)
    k1, k2, k3, k4 = float(Q @ u2), float(aQ @ u2), float(Q @ n0), float(aQ @ n0)
    p = np.zeros(k.P_LEN)
    f = np.zeros(k.F_LEN, np.int64)
    x_arr = (-w * iw) != 0.0
    x_c = A * iw  # x's constant (all of x when w = 0)
    p[k.P_EPS], p[k.P_GTOL], p[k.P_NTOL2] = eps, gtol, ntol2
    p[k.P_HALF_PI] = math.pi / 2
    p[k.P_SIDE] = mir._side
    p[k.P_CXX], p[k.P_CX] = -w * iw, x_c
    p[k.P_CY], p[k.P_CYC] = iw, -w * A * iw
    p[k.P_CZ1], p[k.P_CZ3] = -iw, -2.0 * w * iw
    z2c = iw
    if not x_arr:
        z2c += -iw * (x_c * x_c)
    p[k.P_Z2C] = z2c
    p[k.P_K1], p[k.P_K2], p[k.P_K3], p[k.P_K4] = k1, k2, k3, k4
    xa0c = -A * A
    if A != 0.0 and not x_arr:
        xa0c += A * x_c
    p[k.P_XA0C], p[k.P_A] = xa0c, A
    p[k.P_XRC] = x_c
    p[k.P_MW] = -w
    p[k.P_YBCOEF], p[k.P_YBC] = iw - 1.0, -w * A * iw
    p[k.P_B0], p[k.P_A0] = mir.beta0, mir.alpha0
    p[k.P_NB], p[k.P_NA] = nb, na
    p[k.P_WRAP1], p[k.P_WRAP2] = 0.5 / math.pi, 2 * math.pi
    f[k.F_XARR] = x_arr
    f[k.F_XYARR] = w != 0.0
    f[k.F_XA0X] = A != 0.0 and x_arr
    f[k.F_XA0Y] = k3 != 0.0
    f[k.F_YB0] = 1 if x_arr else (0 if x_c == 0.0 else 2)
    f[k.F_W] = w != 0.0
    yb_arr = (iw - 1.0) != 0.0
    f[k.F_YBARR] = yb_arr
    f[k.F_P1] = 1 if x_arr else (0 if x_c == 0.0 else 2)
    f[k.F_P2] = 1 if yb_arr else (0 if p[k.P_YBC] == 0.0 else 2)
    f[k.F_NEAR] = near_mode
    f[k.F_MASK] = want_mask
    return p, f, np.ascontiguousarray(Q), np.ascontiguousarray(a), np.ascontiguousarray(aQ)
