"""Mirror construction, validation, misalignments, and the forward model against the
paper's matrix form computed independently per point."""
import math

import numpy as np
import pytest

import bench.model._blocks as blocks_mod
from bench.errors import InputError
from bench.model import Mirror, tilt, tilt_basis

from model_reference import mirror_reference, rot

SQ = math.sqrt(0.5)
RNG = np.random.default_rng(20261212)

MISALIGNED = Mirror.planar().perturbed(outer_tilt=(2e-3, -1e-3), inner_tilt=(1.5e-3, 3e-3),
                                       normal_tilt=(-2e-3, 1e-3), beta0=0.01, alpha0=-0.02)
SKEWED = Mirror((0.3, 1.0, 0.2), (0.1, 0.2, 1.0), (1.0, 1.0, 0.1), beta0=0.2, alpha0=0.1)
ALL = [Mirror.planar(), Mirror.y45(), Mirror.x45(), MISALIGNED, SKEWED]


def test_ideal_modes_axes_and_names():
    p, y, x = Mirror.planar(), Mirror.y45(), Mirror.x45()
    np.testing.assert_allclose(p.outer_axis, [-SQ, SQ, 0], atol=1e-16)
    np.testing.assert_allclose(y.outer_axis, [0, 1, 0], atol=0)
    np.testing.assert_allclose(x.outer_axis, [1, 0, 0], atol=0)
    for m in (p, y, x):
        np.testing.assert_allclose(m.inner_axis, [0, 0, 1], atol=0)
        np.testing.assert_allclose(m.rest_normal, [SQ, SQ, 0], atol=1e-16)
    assert (p.name, y.name, x.name) == ("planar", "y45", "x45")
    assert MISALIGNED.name == "general" and Mirror((1, 0, 0)).name == "general"


def test_general_constructor_normalises():
    m = Mirror((0, 3, 0), (0, 0, 0.5), (2, 2, 0))
    np.testing.assert_allclose(m.outer_axis, [0, 1, 0])
    np.testing.assert_allclose(m.inner_axis, [0, 0, 1])
    np.testing.assert_allclose(m.rest_normal, [SQ, SQ, 0])
    np.testing.assert_allclose(m.forward_los(0.1, -0.2), Mirror.y45().forward_los(0.1, -0.2), atol=1e-16)


@pytest.mark.parametrize("args, msg", [
    (((0, 0, 1), (0, 0, 2), (1, 1, 0)), "parallel"),
    (((0, 0, 1), (0, 0, -1), (1, 1, 0)), "parallel"),
    (((1, 0, 0), (0, 0, 1), (0, 1, 0)), "grazing at rest"),
    (((0, 0, 0), (0, 0, 1), (1, 1, 0)), "zero vector"),
    (((1, 0), (0, 0, 1), (1, 1, 0)), "3-vector"),
    (((1, 0, np.nan), (0, 0, 1), (1, 1, 0)), "finite"),
])
def test_invalid_geometry_raises(args, msg):
    with pytest.raises(InputError, match=msg):
        Mirror(*args)


def test_named_unknown_mirror():
    with pytest.raises(InputError, match="unknown mirror 'z45'"):
        Mirror.named("z45")


def test_tilt_basis_is_orthonormal_and_documented():
    for u, p, q in [((0, 0, 1), (0, 1, 0), (-1, 0, 0)), ((1, 0, 0), (0, 0, 1), (0, -1, 0)),
                    ((0, 1, 0), (0, 0, -1), (-1, 0, 0)), ((-SQ, SQ, 0), (SQ, SQ, 0), (0, 0, -1))]:
        pp, qq = tilt_basis(u)
        np.testing.assert_allclose(pp, p, atol=1e-15)
        np.testing.assert_allclose(qq, q, atol=1e-15)
    for _ in range(20):
        u = RNG.normal(size=3)
        p, q = tilt_basis(u)
        u = u / np.linalg.norm(u)
        np.testing.assert_allclose([p @ p, q @ q, p @ q, p @ u, q @ u], [1, 1, 0, 0, 0], atol=1e-15)


def test_tilt_rotates_by_exactly_the_given_angle():
    u = np.array([0, 0, 1.0])
    t = tilt(u, (3e-3, -4e-3))
    assert math.atan2(np.linalg.norm(np.cross(u, t)), u @ t) == pytest.approx(5e-3, rel=1e-12)
    p, q = tilt_basis(u)
    # towards a·p + b·q
    assert t @ p == pytest.approx(math.sin(5e-3) * 0.6, rel=1e-12)
    assert t @ q == pytest.approx(math.sin(5e-3) * -0.8, rel=1e-12)
    np.testing.assert_array_equal(tilt(u, (0, 0)), u)


def test_perturbed_geometry_and_offsets():
    base = Mirror.x45()
    m = base.perturbed(outer_tilt=(1e-3, 0), inner_tilt=(0, 2e-3), normal_tilt=(0, 0), beta0=0.01, alpha0=-0.02)
    np.testing.assert_allclose(m.outer_axis, tilt(base.outer_axis, (1e-3, 0)), atol=0)
    np.testing.assert_allclose(m.inner_axis, tilt(base.inner_axis, (0, 2e-3)), atol=0)
    assert (m.beta0, m.alpha0, m.name) == (0.01, -0.02, "general")
    # index offsets: commanding (β, α) is the unperturbed-offset mirror at (β + β0, α + α0)
    plain = Mirror(m.outer_axis, m.inner_axis, m.rest_normal)
    np.testing.assert_allclose(m.forward_los(0.1, 0.2), plain.forward_los(0.11, 0.18), atol=2e-16)
    # offsets add up on repeated perturbation
    assert m.perturbed(beta0=0.005).beta0 == pytest.approx(0.015, abs=1e-17)
    # zero perturbation reproduces the ideal model exactly
    np.testing.assert_allclose(base.perturbed().forward_los(0.2, -0.1), base.forward_los(0.2, -0.1), atol=0)


def test_normal_tilt_about_inner_axis_equals_alpha_offset():
    # documented degeneracy: calibration must not fit both
    m = Mirror.planar()
    p, q = tilt_basis(m.rest_normal)
    # rotating n0 about the inner axis moves it along a × n0: express that in (p, q)
    d = np.cross(m.inner_axis, m.rest_normal)
    a, b = 1e-3 * (d @ p), 1e-3 * (d @ q)
    np.testing.assert_allclose(m.perturbed(normal_tilt=(a, b)).forward_los(0.1, 0.05),
                               m.perturbed(alpha0=1e-3).forward_los(0.1, 0.05), atol=1e-15)


@pytest.mark.parametrize("m", ALL, ids=lambda m: m.name + repr(m)[:12])
def test_forward_matches_matrix_model(m):
    b = RNG.uniform(-1.2, 1.2, 300)
    a = RNG.uniform(-0.7, 0.7, 300)
    f = m.forward(b, a)
    for k in range(0, 300, 7):
        s, ew, ns, rot = mirror_reference(m, b[k], a[k])
        np.testing.assert_allclose(f.los[k], s, atol=1e-15)
        if -s[1] > 1e-3:
            assert f.ew[k] == pytest.approx(ew, abs=1e-14)
            assert f.ns[k] == pytest.approx(ns, abs=1e-14)
            assert f.trace_x[k] == pytest.approx(s[0] / -s[1], rel=1e-12, abs=1e-14)
            assert f.trace_z[k] == pytest.approx(s[2] / -s[1], rel=1e-12, abs=1e-14)
        assert f.rotation[k] == pytest.approx(rot, abs=1e-13)
    np.testing.assert_allclose(np.linalg.norm(f.los, axis=-1), 1.0, atol=4e-16)
    # the mirror normal is n = C n0
    n = m.normal(b[:5], a[:5])
    np.testing.assert_allclose(n, [_n(m, bb, aa) for bb, aa in zip(b[:5], a[:5])], atol=1e-15)


def _n(m, b, a):
    from model_reference import rot
    return rot(m.outer_axis, b + m.beta0) @ rot(m.inner_axis, a + m.alpha0) @ m.rest_normal


def test_design_example_x45():
    # docs/architecture.md §3: x45 with β = 10.5°, α = 0 gives ns = -10.5°
    f = Mirror.x45().forward(math.radians(10.5), 0.0)
    assert math.degrees(f.ns) == pytest.approx(-10.5, abs=1e-12)
    assert f.ew == pytest.approx(0.0, abs=1e-15)


def test_rest_pose():
    for m in (Mirror.planar(), Mirror.y45(), Mirror.x45()):
        f = m.forward(0.0, 0.0)
        np.testing.assert_allclose(f.los, [0, -1, 0], atol=3e-16)
        assert f.rotation == 0.0 and abs(f.ew) < 1e-15 and f.ns == 0.0


def test_shapes_and_broadcasting():
    m = Mirror.y45()
    b = np.linspace(-0.2, 0.2, 6).reshape(2, 3)
    a = np.array([0.1, -0.1, 0.05])
    f = m.forward(b, a)
    assert f.los.shape == (2, 3, 3) and f.ew.shape == (2, 3) and f.grazing.shape == (2, 3)
    g = m.forward(b, np.broadcast_to(a, (2, 3)).copy())
    np.testing.assert_array_equal(f.los, g.los)
    np.testing.assert_array_equal(f.rotation, g.rotation)
    s = m.forward(0.1, 0.2)
    assert s.los.shape == (3,) and np.ndim(s.ew) == 0 and isinstance(s.ew, np.floating)
    assert m.forward(np.zeros(0), np.zeros(0)).los.shape == (0, 3)
    assert not hasattr(m.forward(b, a), "beta")  # a snapshot of the LOS: the inputs are not kept


def test_los_is_eager_the_rest_lazy_and_cached():
    f = Mirror.planar().forward(np.array([0.1, 0.2]), np.array([0.0, 0.1]))
    assert "los" in f.__dict__  # computed when the result is made
    ew = f.ew
    assert "ns" not in f.__dict__ and "rotation" not in f.__dict__
    assert f.ew is ew  # cached
    _ = f.trace_x
    assert "trace_z" not in f.__dict__


ATTRS = ("los", "ew", "ns", "trace_x", "trace_z", "rotation", "grazing")


def _read(f, order):
    return {k: np.array(getattr(f, k), copy=True) for k in order}


def test_every_reading_order_gives_bit_identical_results():
    b = np.concatenate([RNG.uniform(-0.4, 0.4, 300), [0.0, math.pi / 2, 1e-12, -0.3]])
    a = np.concatenate([RNG.uniform(-0.8, 0.8, 300), [0.0, math.pi / 4, -1e-12, math.pi]])
    for m in (Mirror.planar(), Mirror.y45(), Mirror.x45(), MISALIGNED):
        ref = _read(m.forward(b, a), ATTRS)
        # each attribute read first, and each read last (before the fix, rotation read before
        # los differed from rotation read after it by up to 3e-11 rad), plus 20 shuffles
        orders = [ATTRS[k:] + ATTRS[:k] for k in range(len(ATTRS))]
        orders += [o[::-1] for o in orders]
        orders += [tuple(RNG.permutation(ATTRS)) for _ in range(20)]
        for order in orders:
            got = _read(m.forward(b, a), order)
            for k in ATTRS:
                assert got[k].tobytes() == ref[k].tobytes(), (m, order, k)
        # and the same as one point at a time (chunking and broadcasting change nothing)
        one = m.forward(b[7], a[7])
        for k in ATTRS:
            assert np.asarray(getattr(one, k)).tobytes() == ref[k][7].tobytes(), (m, k)


def test_result_is_a_snapshot_of_the_inputs():
    m = MISALIGNED
    b = RNG.uniform(-0.3, 0.3, 50)
    a = RNG.uniform(-0.3, 0.3, 50)
    expect = _read(m.forward(b.copy(), a.copy()), ATTRS)
    for first in ATTRS:  # edit the inputs after reading one attribute (or none)
        bb, aa = b.copy(), a.copy()
        f = m.forward(bb, aa)
        _ = getattr(f, first)
        bb[:] = 1.0
        aa[:] = -1.0
        got = _read(f, ATTRS)
        for k in ATTRS:
            assert got[k].tobytes() == expect[k].tobytes(), (first, k)
    f = m.forward(b, a)
    for k in ATTRS:  # the caller cannot edit the snapshot either
        with pytest.raises(ValueError):
            getattr(f, k)[...] = 0


def test_rotation_from_los_has_no_cancellation_near_the_object_axis():
    # x45 near α = 45°: s -> e1 and 1 - s_x ~ 1e-12 .. 1e-14. Taken as 1 - s_x it loses up to
    # 3.5e-9 rad of δ (seen); as (s_y² + s_z²)/(1 + s_x) δ matches v = P e2 from the normal.
    m = Mirror.x45()
    for da in (1e-4, 1e-6, 1e-7):
        for beta in (0.3, -0.7):
            n = m.normal(beta, math.pi / 4 - da)
            v = np.array([0.0, 1.0, 0.0]) - 2 * n * n[1]
            ref = math.atan2(v[2], -v[0])
            assert float(m.forward(beta, math.pi / 4 - da).rotation) == pytest.approx(ref, abs=1e-14), (da, beta)


def test_chunk_boundaries(monkeypatch):
    monkeypatch.setattr(blocks_mod, "CHUNK", 1000)
    m = MISALIGNED
    n = 2 * 1000 + 7
    b = RNG.uniform(-0.3, 0.3, n)
    a = RNG.uniform(-0.3, 0.3, n)
    f = m.forward(b, a)
    n_ = m.normal(b, a)
    s = np.array([1.0, 0, 0]) - 2 * n_ * n_[:, :1]
    np.testing.assert_allclose(f.los, s, atol=1e-16)
    np.testing.assert_allclose(f.ew, np.arctan2(s[:, 0], -s[:, 1]), atol=1e-15)
    np.testing.assert_allclose(f.trace_z, s[:, 2] / -s[:, 1], rtol=1e-13, atol=1e-16)
    bi, ai = m.inverse(f.ew, f.ns)
    np.testing.assert_allclose(bi, b, atol=1e-13)
    np.testing.assert_allclose(ai, a, atol=1e-13)


def test_forward_los_out_argument():
    m = Mirror.x45()
    b = np.linspace(-0.3, 0.3, 11)
    out = np.empty((11, 3))
    r = m.forward_los(b, -b, out=out)
    assert r is out
    np.testing.assert_array_equal(out, m.forward(b, -b).los)
    with pytest.raises(InputError, match="shape"):
        m.forward_los(b, b, out=np.empty((10, 3)))


def test_bad_dtype():
    with pytest.raises(InputError, match="float64 or float32"):
        Mirror.planar().forward(0.1, 0.1, dtype=np.int32)


def test_mirror_is_immutable():
    m = Mirror.planar()
    with pytest.raises(AttributeError):
        m.beta0 = 0.1
    with pytest.raises(ValueError):
        m.outer_axis[0] = 1.0
    assert repr(m) == "Mirror.planar()"
    assert repr(MISALIGNED).startswith("Mirror((") and "beta0=0.01" in repr(MISALIGNED)


def test_flipped_rest_normal_is_the_same_mirror():
    # n and -n reflect alike: the inverse must take n* on the mirror's own side
    y, flipped = Mirror.y45(), Mirror((0, 1, 0), (0, 0, 1), (-1, -1, 0))
    b = np.radians([3.0, -7.0, 12.0])
    a = np.radians([-2.0, 5.0, 8.0])
    np.testing.assert_allclose(flipped.forward_los(b, a), y.forward_los(b, a), atol=1e-16)
    ew, ns = y.forward(b, a).ew, y.forward(b, a).ns
    for got, want in zip(flipped.inverse(ew, ns), (b, a)):
        np.testing.assert_allclose(got, want, atol=1e-14)


@pytest.mark.parametrize("m", ALL, ids=lambda m: m.name + repr(m)[:12])
def test_normal_scalar_path_equals_array_path(m):
    for b, a in ((0.1, 0.05), (-0.4, 0.3), (0.0, 0.0)):
        n = m.normal(b, a)
        assert n.shape == (3,)
        np.testing.assert_allclose(n, m.normal(np.array([b]), np.array([a]))[0], atol=3e-16)
        np.testing.assert_allclose(n, _n(m, b, a), atol=1e-15)
