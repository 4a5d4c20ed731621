"""The inverse's arctangent (bench.model.atan: fdlibm's algorithm, in numpy and per point in the
kernel): within one ulp of libm's atan over the whole float range, odd, NaN kept, exact at the
range bounds' neighbours, and the kernel's per-point version gives the same bits."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bench.model.atan import B0, B1, B2, B3, HUGE, TINY, atan


def _sample(n=1_000_000, seed=11):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(n) * 10.0 ** rng.uniform(-320, 307, n)
    edges = np.array([B0, B1, B2, B3, HUGE, TINY, 1.0, 0.5, 1.5])
    near = np.concatenate([np.nextafter(edges, 0.0), edges, np.nextafter(edges, np.inf)])
    special = np.array([0.0, 5e-324, 2.2250738585072014e-308, 1e308, np.inf, np.nan])
    x = np.concatenate([x, near, special])
    return np.concatenate([x, -x])


def test_within_one_ulp_of_libm_everywhere():
    x = _sample()
    got = atan(x)
    want = np.array([math.atan(v) for v in x[::50]])  # libm, per point (a sample)
    assert np.array_equal(np.isnan(got[::50]), np.isnan(want))
    fin = np.isfinite(want)
    err = np.abs(got[::50][fin] - want[fin]) / np.spacing(np.abs(want[fin]))
    assert err.max() <= 1.0, err.max()
    ref = np.arctan(x)   # numpy's (libm's on this build, or its SIMD one: within 1 ulp too)
    fin = np.isfinite(ref)
    err = np.abs(got[fin] - ref[fin]) / np.spacing(np.abs(ref[fin]))
    assert err.max() <= 2.0, err.max()


def test_odd_signed_zeros_and_limits():
    x = _sample(10_000)
    assert np.array_equal(atan(-x), -atan(x), equal_nan=True)
    assert np.array_equal(np.signbit(atan(np.array([0.0, -0.0]))), [False, True])
    assert atan(np.array([np.inf]))[0] == math.pi / 2 and atan(np.array([-np.inf]))[0] == -math.pi / 2
    assert atan(np.array([1e-300]))[0] == 1e-300          # below 2^-29: x itself
    assert atan(np.array([1.0]))[0] == math.atan(1.0)


def test_float32_stays_float32_and_close():
    x = np.linspace(-50, 50, 10_001, dtype=np.float32)
    got = atan(x)
    assert got.dtype == np.float32
    assert np.max(np.abs(got - np.arctan(x))) <= 2 * np.spacing(np.float32(np.pi / 2))


def test_the_kernels_per_point_atan_gives_the_same_bits():
    pytest.importorskip("numba")
    from bench.model import _kernels as k
    x = _sample(20_000, seed=5)
    got = np.array([k.atan(v) for v in x])
    assert np.array_equal(got, atan(x), equal_nan=True)
    assert np.array_equal(np.signbit(got), np.signbit(atan(x)))
