"""No silent answers for other directions: every public function of the model returns the
direction it was asked for, or flags the input (NaN with a mask, UnreachableError, exit 2).
Property tests (hypothesis) per function, plus the regressions that were answered before."""
import contextlib
import io
import json
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from bench.cli import main
from bench.errors import InputError, UnreachableError
from bench.model import (DEFAULT_MOUNTING, GEO_RADIUS, Mirror, earth_point, fov_range, los_from_scan_angles,
                         pointing_error, scan_angles, tilt, tilt_basis)
from bench.model.earth import WGS84_A, WGS84_B

D = math.radians
MISALIGNED = Mirror.planar().perturbed(outer_tilt=(2e-3, -1e-3), inner_tilt=(1.5e-3, 3e-3),
                                       normal_tilt=(-2e-3, 1e-3), beta0=0.01, alpha0=-0.02)
SKEWED = Mirror((0.3, 1.0, 0.2), (0.1, 0.2, 1.0), (1.0, 1.0, 0.1), beta0=0.2, alpha0=0.1)
MIRRORS = [Mirror.planar(), Mirror.y45(), Mirror.x45(), MISALIGNED, SKEWED]
IDS = ["planar", "y45", "x45", "misaligned", "skewed"]
# the inverse flags a pose whose normal is more than 5e-11 from n*: the LOS is then at most
# 4 |dn| = 2e-10 rad from the target
INV_TOL = 2e-10
SPECIAL = [D(x) for x in (150, -150, 179, -179, 180, -180, 90, -90, 89.9999, 370, -370, 0, 10, 360)]

wide = st.one_of(st.floats(-7.0, 7.0), st.sampled_from(SPECIAL))
settings_ = settings(max_examples=60, deadline=None)


def _angle(u, v):
    u = np.asarray(u, float) / np.max(np.abs(u))
    v = np.asarray(v, float) / np.max(np.abs(v))
    return math.atan2(float(np.linalg.norm(np.cross(u, v))), float(u @ v))


# ---------------------------------------------------------------------------------- inverse
@pytest.mark.parametrize("m", MIRRORS, ids=IDS)
@pytest.mark.parametrize("deg", [(150, 150), (-179, 0), (180, 0), (0, 180), (150, -150), (-91, 3), (90, 0)])
def test_targets_without_a_target_plane_direction_are_unreachable(m, deg):
    ew, ns = D(deg[0]), D(deg[1])
    with pytest.raises(UnreachableError, match="must be below 90°"):
        m.inverse(ew, ns)
    b, a, ok = m.inverse(np.array([ew, 0.01]), np.array([ns, 0.02]), return_mask=True)
    assert np.isnan(b[0]) and np.isnan(a[0]) and not ok[0]
    assert ok[1] and np.isfinite(b[1])
    assert np.isnan(los_from_scan_angles(ew, ns)).all()


@pytest.mark.parametrize("m", MIRRORS, ids=IDS)
@settings_
@given(ew=wide, ns=wide)
def test_inverse_points_where_asked_or_flags(m, ew, ns):
    b, a, ok = m.inverse(np.array([ew]), np.array([ns]), return_mask=True)
    target = los_from_scan_angles(ew, ns)
    if ok[0]:
        assert abs(ew) < math.pi / 2 and abs(ns) < math.pi / 2
        assert _angle(m.forward(b[0], a[0]).los, target) <= INV_TOL
        assert m.inverse(ew, ns) == (b[0], a[0])  # the scalar path says the same
    else:
        assert np.isnan(b[0]) and np.isnan(a[0])
        with pytest.raises(UnreachableError):
            m.inverse(ew, ns)


@pytest.mark.parametrize("m", MIRRORS[:3], ids=IDS[:3])
@settings(max_examples=40, deadline=None)
@given(ew=st.floats(-1.55, 1.55), ns=st.floats(-1.55, 1.55))
def test_float32_inverse_points_where_asked_or_flags(m, ew, ns):
    e32, n32 = np.float32(ew), np.float32(ns)
    b, a, ok = m.inverse(np.array([e32]), np.array([n32]), return_mask=True, dtype=np.float32)
    if ok[0]:
        got = m.forward(float(b[0]), float(a[0])).los
        assert _angle(got, los_from_scan_angles(float(e32), float(n32))) <= 4 * 5e-6 + 1e-6
    else:
        assert np.isnan(b[0]) and np.isnan(a[0])


def test_inverse_refuses_complex_and_strings():
    m = Mirror.planar()
    for bad in (0.1 + 0.2j, np.array([0.1 + 0j]), "0.1", b"0.1", np.array(["0.1"]), [True, False], None):
        with pytest.raises(InputError) as exc:
            m.inverse(bad, 0.0)
        assert "Mirror.inverse ew" in str(exc.value)
    with pytest.raises(InputError, match="near"):
        m.inverse(0.1, 0.0, near=("0", 0.0))
    with pytest.raises(InputError, match="do not broadcast"):
        m.inverse(np.zeros(3), np.zeros(4))


# ---------------------------------------------------------------------------------- forward
def _assert_names_no_direction(m, ew, ns):
    assert np.isnan(ew) or np.isnan(ns) or max(abs(ew), abs(ns)) >= math.pi / 2, (ew, ns)
    assert np.isnan(los_from_scan_angles(ew, ns)).all()
    if np.isfinite(ew) and np.isfinite(ns):
        with pytest.raises(UnreachableError):
            m.inverse(ew, ns)



@pytest.mark.parametrize("m", MIRRORS, ids=IDS)
@settings_
@given(beta=st.floats(-7.0, 7.0), alpha=st.floats(-7.0, 7.0))
def test_forward_angles_and_trace_name_the_los_or_are_flagged(m, beta, alpha):
    f = m.forward(np.array([beta]), np.array([alpha]))
    s = f.los[0]
    assert abs(float(s @ s) - 1.0) < 4e-15
    if -s[1] > 0:
        # (ew, ns) -> s is ill-conditioned as -s_y -> 0: a 1-ulp angle moves s by ~1e-16/(-s_y)
        assert _angle(los_from_scan_angles(f.ew[0], f.ns[0]), s) <= 4e-15 / -s[1]
    else:  # no target-plane direction: a pair that names none (NaN or beyond ±90°), refused
        _assert_names_no_direction(m, f.ew[0], f.ns[0])
    if not f.grazing[0]:
        assert _angle((f.trace_x[0], -1.0, f.trace_z[0]), s) <= 4e-15
    else:
        assert not np.isfinite(f.trace_x[0]) and not np.isfinite(f.trace_z[0])
    # the same pose through forward_los and normal: the same direction, bit for bit / to 1e-16
    assert m.forward_los(beta, alpha).tobytes() == m.forward(beta, alpha).los.tobytes()
    n = m.normal(beta, alpha)
    assert np.max(np.abs(np.array([1.0, 0, 0]) - 2 * n * n[0] - s)) < 4e-15


def test_forward_refuses_complex_and_strings_without_warnings():
    import warnings
    m = Mirror.planar()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for bad in (np.array([0.1 + 0.1j]), 0.1j, "0.1", np.array(["0.1", "0.2"]), [None]):
            with pytest.raises(InputError, match="Mirror.forward beta"):
                m.forward(bad, 0.0)
            with pytest.raises(InputError, match="Mirror.forward_los alpha"):
                m.forward_los(0.0, bad)
            with pytest.raises(InputError, match="Mirror.normal"):
                m.normal(bad, 0.0)
    with pytest.raises(InputError, match="do not broadcast"):
        m.forward(np.zeros(2), np.zeros(3))


# ------------------------------------------------------------------ scan angles <-> LOS
finite = st.floats(-1e3, 1e3, allow_nan=False).filter(lambda x: x == 0 or abs(x) > 1e-3)
vec = st.tuples(finite, finite, finite)
scale_exp = st.integers(-700, 700)


@settings_
@given(v=vec, k=scale_exp)
def test_scan_angles_name_the_los_or_are_nan(v, k):
    v0 = np.array(v)
    v = v0 * 2.0 ** k
    ew, ns = scan_angles(v)
    if np.all(v == 0):
        assert np.isnan(ew) and np.isnan(ns)
    elif not -v[1] > 0:
        _assert_names_no_direction(Mirror.planar(), ew, ns)
        assert np.array_equal((ew, ns), scan_angles(v * 2.0 ** -k), equal_nan=True)
    else:
        assert _angle(los_from_scan_angles(ew, ns), v) <= 4e-15 * np.linalg.norm(v0) / -v0[1]
        assert (ew, ns) == scan_angles(v * 2.0 ** -k)  # any length: exactly the same


@settings_
@given(ew=wide, ns=wide)
def test_los_from_scan_angles_has_those_angles_or_is_nan(ew, ns):
    s = los_from_scan_angles(ew, ns)
    if abs(ew) < math.pi / 2 and abs(ns) < math.pi / 2:
        assert abs(float(s @ s) - 1.0) < 1e-15
        e2, n2 = scan_angles(s)
        assert abs(e2 - ew) <= 1e-15 * max(1, abs(ew)) and abs(n2 - ns) <= 1e-15 * max(1, abs(ns))
    else:  # 370° is not 10°, 150° is not -30°
        assert np.isnan(s).all()


def test_scan_angle_helpers_refuse_bad_vectors():
    for bad in (np.zeros(2), np.zeros((4, 4)), np.ones(3, complex), ["1", "0", "-1"], 3.0):
        with pytest.raises(InputError, match="scan_angles los"):
            scan_angles(bad)
    with pytest.raises(InputError, match="los_from_scan_angles ew"):
        los_from_scan_angles("0.1", 0.0)


# --------------------------------------------------------------------------- pointing error
@settings_
@given(a=vec, b=vec, ka=scale_exp, kb=scale_exp)
def test_pointing_error_is_independent_of_length(a, b, ka, kb):
    a, b = np.array(a), np.array(b)
    ref = pointing_error(a, b)
    got = pointing_error(a * 2.0 ** ka, b * 2.0 ** kb)  # powers of two: exactly the same bits
    for x, y in ((ref.total, got.total), (ref.ew, got.ew), (ref.ns, got.ns)):
        assert np.array_equal(x, y, equal_nan=True)
    dec = pointing_error(a * 1e-200, b * 1e200)  # rounded scalings: within the rounding of the input
    for x, y in ((ref.total, dec.total), (ref.ew, dec.ew), (ref.ns, dec.ns)):
        assert (np.isnan(x) and np.isnan(y)) or abs(x - y) <= 1e-15
    if np.all(a == 0) or np.all(b == 0):
        assert np.isnan(ref.total)
    else:
        assert ref.total == pytest.approx(_angle(a, b), abs=1e-15)


@pytest.mark.parametrize("scale", [1e-200, 1e200, 1e-300, 1e300, 2.0**-1000, 2.0**1000])
def test_pointing_error_regression_extreme_lengths(scale):
    # before: 1e-200 squared to 0 (total 0: a perfect hit) and 1e200 to inf (NaN)
    a = np.array([0.1, -1.0, 0.2])
    b = np.array([0.1 + 1e-6, -1.0, 0.2])
    ref = pointing_error(a, b)
    assert ref.total == pytest.approx(9.66e-7, rel=1e-2)
    e = pointing_error(a * scale, b * scale)
    assert e.total == pytest.approx(ref.total, rel=1e-9)
    assert e.ew == pytest.approx(ref.ew, rel=1e-9) and e.ns == pytest.approx(ref.ns, abs=1e-15)


def test_pointing_error_refuses_wrong_shapes_complex_and_strings():
    good = np.array([0.0, -1.0, 0.0])
    for bad in (np.zeros(2), np.zeros(4), np.zeros((5, 2)), good.astype(complex), ["0", "-1", "0"], "x"):
        with pytest.raises(InputError, match="pointing_error los_a"):
            pointing_error(bad, good)
        with pytest.raises(ValueError):  # the model's own error is a ValueError
            pointing_error(good, bad)
    with pytest.raises(InputError, match="do not broadcast"):
        pointing_error(np.zeros((4, 3)), np.zeros((5, 3)))


def test_angles_without_a_definition_are_nan_not_zero():
    # (0, 0, 1) has no E/W angle (atan2(0, 0) said 0: the same as the target's)
    e = pointing_error([0.0, 0.0, 1.0], [0.0, -1.0, 0.0])
    assert e.total == pytest.approx(math.pi / 2, abs=1e-15) and np.isnan(e.ew) and e.ns == pytest.approx(math.pi / 2)
    assert np.isnan(scan_angles([0.0, 0.0, 1.0])[0]) and scan_angles([0.0, 0.0, 1.0])[1] == math.pi / 2
    assert np.isnan(scan_angles([1.0, 0.0, 0.0])[1]) and np.isnan(scan_angles([0.0, 0.0, 0.0])).all()
    f = Mirror.planar().forward(0.0, -math.pi / 4)  # normal along x: s = -e1, s_y = s_z = 0
    assert np.isnan(f.ns) and np.isnan(scan_angles(f.los)[1])
    assert f.ew == -math.pi / 2 and bool(f.grazing)
    e = pointing_error([0.1, 0.5, 0.0], [0.1, -1.0, 0.0])  # behind the plane: angles beyond 90°
    assert np.isfinite(e.total) and abs(e.ew) > 0 and np.isfinite(e.ns)


# ------------------------------------------------------------------------------ earth point
def _ecef_dir(los, sub_lon, M):
    en = np.asarray(los, float) @ np.asarray(M, float).T  # (east, north, nadir)
    d = np.array([-en[2], en[0], en[1]])                  # sub-satellite frame
    c, s = math.cos(sub_lon), math.sin(sub_lon)
    return np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])


def _surface(lat, lon):
    e2 = 1 - (WGS84_B / WGS84_A) ** 2
    N = WGS84_A / math.sqrt(1 - e2 * math.sin(lat) ** 2)
    return np.array([N * math.cos(lat) * math.cos(lon), N * math.cos(lat) * math.sin(lon),
                     N * (1 - e2) * math.sin(lat)])


def _misses(d, sat):
    # independent test on the sphere-scaled ellipsoid: closest approach beyond the radius
    k = WGS84_A / WGS84_B
    d = d * np.array([1, 1, k]) / np.max(np.abs(d))
    p = sat * np.array([1, 1, k])
    t = -(p @ d) / (d @ d)
    return t <= 0 or np.linalg.norm(p + t * d) > WGS84_A * (1 - 1e-12)


@settings_
@given(ew=st.floats(-0.2, 0.2), ns=st.floats(-0.2, 0.2), k=scale_exp, sub_lon=st.floats(-3.2, 3.2),
       rpy=st.tuples(st.floats(-0.05, 0.05), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05)))
def test_earth_point_lies_on_the_line_of_sight_or_is_nan(ew, ns, k, sub_lon, rpy):
    from bench.scene.config import mounting_matrix
    M = np.asarray(mounting_matrix(*rpy), float)
    v = los_from_scan_angles(ew, ns) * 2.0 ** k
    lat, lon = earth_point(v, sub_lon, M)
    d = _ecef_dir(v, sub_lon, M)
    sat = GEO_RADIUS * np.array([math.cos(sub_lon), math.sin(sub_lon), 0.0])
    if np.isnan(lat):
        assert np.isnan(lon) and _misses(d, sat)
    else:
        assert _angle(_surface(lat, lon) - sat, d) <= 1e-12
    assert np.array_equal(earth_point(v * 2.0 ** -k, sub_lon, M), (lat, lon), equal_nan=True)
    l2 = earth_point(v * 2.0 ** -k * 1e-200, sub_lon, M)
    assert (np.isnan(lat) and np.isnan(l2[0])) or abs(l2[0] - lat) + abs(l2[1] - lon) <= 1e-14


@pytest.mark.parametrize("scale", [1e-200, 1e200, 1e-300, 1e300])
def test_earth_point_regression_extreme_lengths(scale):
    v = los_from_scan_angles(D(3.0), D(-4.5))
    ref = earth_point(v)
    assert np.isfinite(ref).all()
    got = earth_point(v * scale)  # before: (nan, nan) at 1e±200, at 1e-300 and at 1e300
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-14)


def test_earth_point_refuses_bad_input():
    v = los_from_scan_angles(0.01, 0.01)
    for bad in (np.zeros(2), np.zeros((3, 4)), v.astype(complex), ["0", "-1", "0"]):
        with pytest.raises(InputError, match="earth_point los"):
            earth_point(bad)
    for M in (2 * DEFAULT_MOUNTING, DEFAULT_MOUNTING * [[1], [1], [-1]], np.ones((3, 3)), np.eye(2)):
        with pytest.raises(InputError, match="mounting"):  # would send the LOS elsewhere
            earth_point(v, 0.0, M)
    for sub in ("0.5", 0.5j, float("nan")):
        with pytest.raises(InputError, match="sub_lon"):
            earth_point(v, sub)


# -------------------------------------------------------------------------------- fov range
@pytest.mark.parametrize("m", [MIRRORS[2], MISALIGNED], ids=["x45", "misaligned"])
@settings(max_examples=2, deadline=None)
@given(fe=st.floats(0.01, 0.7), fn=st.floats(0.01, 0.7))
def test_fov_range_points_are_in_the_field_and_give_the_maxima(m, fe, fn):
    r = fov_range(m, fe, fn, n_edge=21, n_grid=5)
    for (e, n), value, k in ((r.beta_at, r.beta_max, 0), (r.alpha_at, r.alpha_max, 1),
                             (r.rotation_at, r.rotation_max, 2)):
        assert abs(e) <= fe / 2 and abs(n) <= fn / 2
        b, a = m.inverse(e, n)
        assert _angle(m.forward(b, a).los, los_from_scan_angles(e, n)) <= INV_TOL
        got = (abs(b), abs(a), abs(float(m.forward(b, a).rotation)))[k]
        assert got == pytest.approx(value, abs=1e-15)


def test_fov_range_refuses_strings_complex_and_the_horizon():
    m = Mirror.planar()
    for bad in ("0.4", 0.4j, np.array([0.4])):
        with pytest.raises(InputError, match="fov_range fov_ew"):
            fov_range(m, bad, 0.3)
    with pytest.raises(InputError, match="n_edge"):
        fov_range(m, 0.3, 0.3, n_edge="21")
    with pytest.raises(UnreachableError, match="horizon"):
        fov_range(m, math.pi, 0.3)


# ------------------------------------------------------------------------ tilt / perturbed
tilt_pair = st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)).filter(lambda t: math.hypot(*t) < 3.1)


@settings_
@given(u=vec.filter(lambda v: np.max(np.abs(v)) > 0), t=tilt_pair)
def test_tilt_turns_by_the_angle_asked_towards_the_direction_asked(u, t):
    u = np.array(u) / np.linalg.norm(u)
    v = tilt(u, t)
    ang = math.hypot(*t)
    assert _angle(u, v) == pytest.approx(ang, abs=2e-15)
    if ang > 1e-6:
        p, q = tilt_basis(u)
        w = v - u * float(v @ u)  # the part perpendicular to u lies along a p + b q
        assert _angle(w, t[0] * p + t[1] * q) <= 1e-9


def _rodrigues(k, x):
    k = np.asarray(k, float)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(x) * K + (1 - math.cos(x)) * K @ K


@settings(max_examples=50, deadline=None)
@given(to=tilt_pair, ti=tilt_pair, tn=tilt_pair, b0=st.floats(-0.5, 0.5), a0=st.floats(-0.5, 0.5),
       beta=st.floats(-0.6, 0.6), alpha=st.floats(-0.6, 0.6))
def test_perturbed_mirror_points_where_its_geometry_says(to, ti, tn, b0, a0, beta, alpha):
    base = Mirror.planar()
    small = lambda t: (t[0] * 1e-2, t[1] * 1e-2)  # noqa: E731
    try:
        m = base.perturbed(outer_tilt=small(to), inner_tilt=small(ti), normal_tilt=small(tn), beta0=b0, alpha0=a0)
    except InputError:
        return
    np.testing.assert_allclose(m.outer_axis, tilt(base.outer_axis, small(to)), rtol=0, atol=4e-16)
    np.testing.assert_allclose(m.rest_normal, tilt(base.rest_normal, small(tn)), rtol=0, atol=4e-16)
    C = _rodrigues(m.outer_axis, beta + b0) @ _rodrigues(m.inner_axis, alpha + a0)
    n = C @ m.rest_normal
    s = np.array([1.0, 0, 0]) - 2 * n * n[0]
    assert _angle(m.forward(beta, alpha).los, s) <= 1e-14


def test_tilt_and_perturbed_refuse_bad_pairs():
    m = Mirror.planar()
    for bad in ((1e-3, 0, 0), (1e-3,), ("1e-3", 0), (1e-3j, 0), (float("nan"), 0)):
        with pytest.raises(InputError, match="tilt"):
            m.perturbed(outer_tilt=bad)
    for bad in ("0.1", 0.1j):
        with pytest.raises(InputError, match="beta0"):
            m.perturbed(beta0=bad)
        with pytest.raises(InputError, match="rest_normal"):
            Mirror((1, 0, 0), (0, 0, 1), (1, bad, 0))


# ------------------------------------------------------------------------------------- CLI
def _cli(*argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["model", *argv])
    return code, out.getvalue(), err.getvalue()


@settings(max_examples=30, deadline=None)
@given(mode=st.sampled_from(["planar", "y45", "x45"]),
       ew=st.one_of(st.floats(-200, 200), st.sampled_from([150.0, -179.0, 180.0, 90.0, 89.9999, 370.0])),
       ns=st.one_of(st.floats(-200, 200), st.sampled_from([150.0, -179.0, 180.0, -90.0, 0.0])))
def test_cli_inverse_prints_the_pose_for_the_target_or_exits_2(mode, ew, ns):
    code, out, err = _cli("inverse", "--mirror", mode, f"--ew={ew!r}", f"--ns={ns!r}", "--json")
    if code == 0:
        assert err == "" and abs(ew) < 90 and abs(ns) < 90
        d = json.loads(out)
        assert _angle(d["los"], los_from_scan_angles(D(ew), D(ns))) <= INV_TOL
        assert _angle(Mirror.named(mode).forward(D(d["beta_deg"]), D(d["alpha_deg"])).los,
                      los_from_scan_angles(D(ew), D(ns))) <= INV_TOL
    else:
        assert code == 2 and out == ""
        assert err.startswith("bench: ") and len(err.strip().splitlines()) == 1 and "out of reach" in err


@settings(max_examples=25, deadline=None)
@given(mode=st.sampled_from(["planar", "y45", "x45"]), beta=st.floats(-400, 400), alpha=st.floats(-400, 400))
def test_cli_forward_prints_the_los_of_the_pose_or_exits_2(mode, beta, alpha):
    code, out, err = _cli("forward", "--mirror", mode, f"--beta={beta!r}", f"--alpha={alpha!r}", "--json")
    f = Mirror.named(mode).forward(D(beta), D(alpha))
    if code == 0:
        d = json.loads(out)
        assert not f.grazing and d["los"] == f.los.tolist()
        # degrees and back: a few ulps of angle, magnified by 1/(-s_y) near grazing
        assert _angle(los_from_scan_angles(D(d["ew_deg"]), D(d["ns_deg"])), d["los"]) <= 2e-14 / -d["los"][1]
    else:
        assert code == 2 and out == "" and bool(f.grazing) and "grazing incidence" in err


@pytest.mark.parametrize("argv", [
    ["inverse", "--mirror", "planar", "--ew", "150", "--ns", "150"],   # before: exit 0, pose of -30°, -30°
    ["inverse", "--mirror", "planar", "--ew", "-179", "--ns", "0"],
    ["inverse", "--mirror", "y45", "--ew", "180", "--ns", "0"],
    ["inverse", "--mirror", "x45", "--ew", "370", "--ns", "0"],
])
def test_cli_inverse_regressions_exit_2(argv):
    code, out, err = _cli(*argv)
    assert code == 2 and out == "" and err.startswith("bench: ") and "below 90°" in err
    assert len(err.strip().splitlines()) == 1


# ------------------------------------------------------------------------- errors, layering
def test_model_errors_are_the_applications_input_errors():
    from bench import errors
    from bench.model import ModelInputError
    from bench.model import UnreachableError as ModelUnreachable
    assert errors.InputError is ModelInputError and errors.UnreachableError is ModelUnreachable
    assert issubclass(ModelInputError, ValueError) and issubclass(ModelInputError, errors.BenchError)
    assert ModelInputError("x", where="w").exit_code == errors.EXIT_BAD_INPUT
    with pytest.raises(errors.InputError):
        pointing_error(np.zeros(2), np.zeros(3))


def test_the_model_imports_nothing_of_the_application():
    import subprocess
    import sys
    code = ("import sys, bench.model; print(sorted(m for m in sys.modules if m.startswith('bench') "
            "and m != 'bench' and not m.startswith('bench.model')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


@pytest.mark.parametrize("m", MIRRORS, ids=IDS)
def test_inverse_check_is_the_same_for_a_few_points_and_for_arrays(m, monkeypatch):
    # chunks of <= _SMALL points check their poses with Python floats, bigger ones with numpy:
    # the same flags and poses over the whole front hemisphere, grazing edges included
    import bench.model.inverse as inverse_mod
    rng = np.random.default_rng(7)
    ew = np.concatenate([rng.uniform(-1.5707, 1.5707, 3000), rng.uniform(1.55, 1.5707963, 500) * rng.choice([-1, 1], 500)])
    ns = np.concatenate([rng.uniform(-1.5707, 1.5707, 3000), rng.uniform(-1.5707, 1.5707, 500)])
    b1, a1, ok1 = m.inverse(ew, ns, return_mask=True)
    monkeypatch.setattr(inverse_mod, "_SMALL", 10**6)
    b2, a2, ok2 = m.inverse(ew, ns, return_mask=True)
    assert np.array_equal(ok1, ok2)
    assert np.array_equal(b1, b2, equal_nan=True) and np.array_equal(a1, a2, equal_nan=True)
    assert (~ok1).sum() > 0 or m.name == "y45"  # near grazing some targets are flagged
