"""The compiled kernels (bench/model/_kernels.py) against the numpy path, at the smallest size
that takes them (``_accel.MIN_POINTS``), over the property-test generators of tests/model.

The stated bound: bit-for-bit (signed zeros and NaN included) wherever numpy's sin/cos give
libm's values, which is every point measured on the project's VM (numpy 2.4.6 on AVX2:
0 ULP over the generators below and 8e5 uniform points). Where a numpy build's SIMD sin/cos
differ from libm (the test measures it), lines of sight may differ by the last bits of a
unit vector: |Δ| <= ``FWD_ABS`` (the model's float64 accuracy, README), and the inverse's
poses by ``INV_ABS``; flags must agree."""
from __future__ import annotations

import json
import math
import subprocess
import sys
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from test_directions import IDS, MIRRORS, wide  # the generators of the direction properties
from test_inverse import angles  # the round-trip generator (±20°)

from bench.model import _accel

pytest.importorskip("numba")

N = _accel.MIN_POINTS
FWD_ABS = 4 * 2.0**-53
INV_ABS = 1e-13
settings_ = settings(max_examples=25, deadline=None)
pairs_wide = st.lists(st.tuples(wide, wide), min_size=1, max_size=64)
pairs_field = st.lists(st.tuples(angles, angles), min_size=1, max_size=64)
SPECIAL_IN = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e300, -1e-300, math.pi / 2, -math.pi / 2]


def _inputs(pts, seed=0, spread=7.0):
    """N points: the drawn pairs, the special values, the rest uniform in ±spread."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-spread, spread, (N, 2))
    k = len(pts)
    x[:k] = pts
    s = len(SPECIAL_IN)
    x[k:k + s, 0] = SPECIAL_IN
    x[k + s:k + 2 * s, 1] = SPECIAL_IN
    return np.ascontiguousarray(x[:, 0]), np.ascontiguousarray(x[:, 1])


def _libm_exact(*xs):
    """True where numpy's sin and cos of every input are libm's (math.sin/math.cos)."""
    for x in xs:
        for f, g in ((np.sin, math.sin), (np.cos, math.cos)):
            ref = np.array([g(v) if math.isfinite(v) else math.nan for v in x.tolist()])
            with np.errstate(invalid="ignore"):
                got = np.where(np.isfinite(x), f(x), np.nan)
            if not np.array_equal(got, ref, equal_nan=True):
                return False
    return True


def _same_bits(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    nan = np.isnan(a) & np.isnan(b)
    return bool(np.all(nan | (a.view(np.int64) == b.view(np.int64))))


def _agree(got, ref, tol, exact):
    got, ref = np.asarray(got), np.asarray(ref)
    assert np.array_equal(np.isnan(got), np.isnan(ref))
    if exact:
        assert _same_bits(got, ref)
    else:
        fin = np.isfinite(ref)
        assert np.array_equal(got[~fin], ref[~fin], equal_nan=True)
        assert np.max(np.abs(got[fin] - ref[fin]), initial=0.0) <= tol


def test_the_threshold_chooses_the_path():
    assert _accel.kernels(N - 1, np.float64) is None
    assert _accel.kernels(N, np.float32) is None  # float32 stays numpy
    assert _accel.kernels(N, np.float64) is not None
    with _accel.numpy_only():
        assert _accel.kernels(N, np.float64) is None
        assert _accel.status() == "numpy (forced)"
    assert _accel.status().startswith("numba kernel (numba ")


@pytest.mark.parametrize("m", MIRRORS, ids=IDS)
@settings_
@given(pts=pairs_wide)
def test_forward_kernel_is_the_numpy_path(m, pts):
    b, a = _inputs(pts)
    got = m.forward(b, a)
    with _accel.numpy_only(), np.errstate(invalid="ignore"):  # numpy warns on sin(inf)
        ref = m.forward(b, a)
    _agree(got.los, ref.los, FWD_ABS, _libm_exact(b, a))
    assert np.array_equal(got.grazing, ref.grazing)
    assert not got.los.flags.writeable  # still a read-only snapshot
    out = np.empty((N, 3))
    assert m.forward_los(b, a, out=out) is out
    _agree(out, ref.los, FWD_ABS, _libm_exact(b, a))


@pytest.mark.parametrize("m", MIRRORS, ids=IDS)
@settings_
@given(pts=pairs_wide, near=st.sampled_from(["none", "scalar", "array"]))
def test_inverse_kernel_is_the_numpy_path(m, pts, near):
    ew, ns = _inputs(pts, spread=2.0)
    rng = np.random.default_rng(1)
    nr = {"none": None, "scalar": (0.3, -0.2),
          "array": (rng.uniform(-3.5, 3.5, N), rng.uniform(-3.5, 3.5, N))}[near]
    got = m.inverse(ew, ns, near=nr, return_mask=True)
    with _accel.numpy_only():
        ref = m.inverse(ew, ns, near=nr, return_mask=True)
    exact = _libm_exact(ew, ns)
    _agree(got[0], ref[0], INV_ABS, exact)
    _agree(got[1], ref[1], INV_ABS, exact)
    assert np.array_equal(got[2], ref[2])
    plain = m.inverse(ew, ns, near=nr)  # no mask asked: the same poses
    assert _same_bits(plain[0], got[0]) and _same_bits(plain[1], got[1])


@pytest.mark.parametrize("m", MIRRORS, ids=IDS)
@settings_
@given(pts=pairs_field)
def test_inverse_kernel_round_trip_in_the_field(m, pts):
    ew, ns = _inputs(pts, spread=math.radians(20))
    b, a, ok = m.inverse(ew, ns, return_mask=True)
    with _accel.numpy_only():
        ref = m.inverse(ew, ns, return_mask=True)
    exact = _libm_exact(ew, ns)
    _agree(b, ref[0], INV_ABS, exact)
    _agree(a, ref[1], INV_ABS, exact)
    assert np.array_equal(ok, ref[2])


def test_bit_for_bit_on_this_machine_where_numpy_sin_cos_are_libm():
    rng = np.random.default_rng(5)
    b, a = rng.uniform(-7, 7, N), rng.uniform(-7, 7, N)
    if not _libm_exact(b, a):
        pytest.skip("numpy's sin/cos differ from libm's on this build: the bounded tests apply")
    m = MIRRORS[-1]  # skewed, with index offsets: every term of the kernels
    got = m.forward(b, a).los
    bi, ai, ok = m.inverse(b / 3, a / 3, near=(0.1, 0.2), return_mask=True)
    with _accel.numpy_only():
        assert _same_bits(got, m.forward(b, a).los)
        rb, ra, rok = m.inverse(b / 3, a / 3, near=(0.1, 0.2), return_mask=True)
    assert _same_bits(bi, rb) and _same_bits(ai, ra) and np.array_equal(ok, rok)
    assert ok.sum() > N / 4  # a test of real poses, not of NaN against NaN


def test_kernels_write_straight_into_the_outputs():
    m = MIRRORS[0]
    n = 300_000
    rng = np.random.default_rng(2)
    b, a = rng.uniform(-0.2, 0.2, n), rng.uniform(-0.1, 0.1, n)
    m.forward(b[:N], a[:N]), m.inverse(b[:N], a[:N])  # compiled (or loaded) before measuring
    for call, out_bytes in ((lambda: m.forward(b, a).los, n * 24), (lambda: m.inverse(b, a), n * 16)):
        tracemalloc.start()
        r = call()
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        del r
        assert peak <= 1.01 * out_bytes, (peak, out_bytes)


_SMALL_CALLS = """
import sys, numpy as np
from bench.model import Mirror
m = Mirror.planar()
x = np.linspace(-0.2, 0.2, {n})
m.forward(x, x).los; m.inverse(x, x); m.forward(0.1, 0.2).ew; m.inverse(0.1, 0.2)
print('numba' in sys.modules)
"""


def test_small_calls_never_import_numba():
    out = subprocess.run([sys.executable, "-c", _SMALL_CALLS.format(n=N - 1)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


_NO_NUMBA = """
import sys, json, numpy as np
sys.modules['numba'] = None  # import numba raises ImportError
from bench.model import Mirror, _accel
m = Mirror.planar()
x = np.linspace(-0.2, 0.2, {n})
los = m.forward(x, x[::-1]).los
b, a = m.inverse(x, x[::-1])
m.forward(x, x).los  # a second big call: no second warning
with _accel.numpy_only():
    same = bool(np.array_equal(los, m.forward(x, x[::-1]).los) and np.array_equal(b, m.inverse(x, x[::-1])[0]))
print(json.dumps({{"same": same, "status": _accel.status(), "finite": bool(np.isfinite(b).all())}}))
"""


def test_without_numba_the_model_runs_on_numpy_and_says_so_in_one_line():
    out = subprocess.run([sys.executable, "-c", _NO_NUMBA.format(n=N)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["same"] and r["finite"]
    assert r["status"].startswith("numpy (numba not importable: ModuleNotFoundError: import of numba halted")
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr
    assert "ModelKernelWarning" in lines[0] and "runs on numpy" in lines[0]


def test_read_only_inputs_take_the_one_compiled_kernel():
    from bench.model import _kernels
    m = MIRRORS[3]
    x = np.linspace(-0.3, 0.3, N)
    f = m.forward(x, x[::-1])
    assert not f.ew.flags.writeable
    got = m.inverse(f.ew, f.ns, near=(f.ew * 0, f.ns * 0), return_mask=True)
    with _accel.numpy_only():
        ref = m.inverse(f.ew, f.ns, near=(f.ew * 0, f.ns * 0), return_mask=True)
    assert _same_bits(got[0], ref[0]) and _same_bits(got[1], ref[1]) and got[2].all()
    out = np.empty((N, 3))
    m.forward_los(f.ew, f.ns, out=out)  # read-only beta, alpha
    assert len(_kernels.inverse.signatures) == 1 and len(_kernels.forward_los.signatures) == 1


def test_the_inverse_arctangent_is_atan2_within_an_ulp():
    """Both paths take atan2(Y, X) as atan(Y / X) where X > 0 (half libm's atan2 cost): within
    one ulp of atan2 there, over magnitudes from 1e-300 to 1e300 and every quadrant; atan2
    itself where X <= 0 or NaN, signed zeros and infinities included."""
    from bench.model import _kernels as k
    from bench.model.inverse import _angle

    rng = np.random.default_rng(7)
    y = rng.standard_normal(200_000) * 10.0 ** rng.uniform(-300, 300, 200_000)
    x = rng.standard_normal(200_000) * 10.0 ** rng.uniform(-300, 300, 200_000)
    special = np.array([0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 5e-324])
    y = np.concatenate([y, np.repeat(special, special.size)])
    x = np.concatenate([x, np.tile(special, special.size)])
    want = np.arctan2(y, x)
    got = np.empty_like(y)
    with np.errstate(all="ignore"):
        _angle(y, x, got)
    ulp = np.spacing(np.abs(want))
    fin = np.isfinite(want)
    assert np.all(np.abs(got[fin] - want[fin]) <= ulp[fin]), float(np.max(np.abs(got - want)[fin] / ulp[fin]))
    assert np.array_equal(np.isnan(got), np.isnan(want))
    # the kernel's per-point twin gives the same bits
    for yi, xi, gi in zip(y[::997], x[::997], got[::997]):
        assert np.array_equal(k.angle(yi, xi), gi, equal_nan=True)
    # the signs of zero results are atan2's
    assert np.array_equal(np.signbit(got[want == 0]), np.signbit(want[want == 0]))
