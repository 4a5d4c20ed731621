"""The scalar path (bench.model.scalar) against the array path, value for value.

Bound: |scalar - array| <= TOL = max(1e-15, 4 ulp) for every angle (rad) and unit-vector
component, and NaN exactly where the array path has NaN. Why that bound: the scalar path
repeats the array path's operations in its order, in IEEE doubles, with the same libm
functions (math.sin/cos/atan2/asin/sqrt and libm's hypot are what numpy's float64 ufuncs
call on this build: the tests find them equal to the last bit). What may differ is only
the order (or fusing) of a three-term sum that numpy leaves to einsum or BLAS: a last-bit
rounding of a quantity of size <= 1 after scaling, i.e. a few ulps, < 1e-15 rad for angles
below π/2 and at most 4 ulps of π (1.8e-15) for angles up to π. Earth points on a
non-default mounting (a rotation with general entries: the array path's matmul runs through
BLAS with fused multiply-adds) get 1e-13 rad: a last-bit difference of the discriminant is
magnified by its square root near the limb (3e-14 rad measured 1e-6 rad from the limb).

Property tests draw from hypothesis (no derandomize here: the suite's profile decides).
"""
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from bench.model import Mirror, earth_point, los_from_scan_angles, pointing_error
from bench.model import scalar as S

TOL = 1e-15
EARTH_TOL_GENERAL = 1e-13
HALF_PI = math.pi / 2

MODES = [Mirror.planar(), Mirror.y45(), Mirror.x45()]
CALIBRATED = Mirror.planar().perturbed(outer_tilt=(1.2e-3, -2.1e-3), inner_tilt=(3e-4, 9e-4),
                                       normal_tilt=(-2e-3, 5e-4), beta0=0.013, alpha0=-0.021)

tilt = st.tuples(st.floats(-5e-3, 5e-3), st.floats(-5e-3, 5e-3))


@st.composite
def mirrors(draw):
    """The three ideal modes, a calibration-like perturbed gimbal of each, and a drawn one."""
    pick = draw(st.integers(0, 4))
    if pick < 3:
        return MODES[pick]
    if pick == 3:
        return CALIBRATED
    base = draw(st.sampled_from(MODES))
    return base.perturbed(outer_tilt=draw(tilt), inner_tilt=draw(tilt), normal_tilt=draw(tilt),
                          beta0=draw(st.floats(-0.05, 0.05)), alpha0=draw(st.floats(-0.05, 0.05)))


SPECIAL_ANGLES = [0.0, -0.0, HALF_PI, -HALF_PI, math.pi / 4, -math.pi / 4, math.pi, -math.pi,
                  math.nextafter(HALF_PI, 0), math.nextafter(HALF_PI, 4), math.nextafter(math.pi / 4, 0),
                  1e-10, -1e-10, 5e-324, 1e300, -1e300, math.inf, -math.inf, math.nan]
angles = st.one_of(st.floats(-math.pi, math.pi), st.floats(-0.3, 0.3), st.sampled_from(SPECIAL_ANGLES),
                   st.sampled_from([HALF_PI, -HALF_PI, math.pi / 4, -math.pi / 4]).flatmap(
                       lambda c: st.floats(-1e-6, 1e-6).map(lambda d: c + d)))


def tol_for(x, y, base=TOL):
    return max(base, 4 * math.ulp(max(abs(x), abs(y))))


def assert_same(got, want, base=TOL, what=""):
    got = [float(v) for v in np.ravel(got)]
    want = [float(v) for v in np.ravel(want)]
    assert len(got) == len(want)
    for k, (g, w) in enumerate(zip(got, want)):
        if math.isnan(w) or math.isnan(g):
            assert math.isnan(w) and math.isnan(g), f"{what}[{k}]: scalar {g!r}, array {w!r}"
        elif math.isinf(w) or math.isinf(g):
            assert g == w, f"{what}[{k}]: scalar {g!r}, array {w!r}"
        else:
            assert abs(g - w) <= tol_for(g, w, base), f"{what}[{k}]: scalar {g!r}, array {w!r}, diff {g - w:.3g}"


def _array_forward(m, b, a):
    with np.errstate(all="ignore"):
        f = m.forward(b, a)
        return f.los, f.rotation


# -- forward -------------------------------------------------------------------------------------

@given(mirrors(), angles, angles)
@settings(max_examples=400, deadline=None)
def test_forward_matches_the_array_path(m, b, a):
    los, rot = _array_forward(m, b, a)
    s, r = S.forward(m, b, a)
    assert_same(s, los, what="los")
    assert_same([r], [rot], what="rotation")
    assert_same(S.forward_los(m, b, a), los, what="forward_los")


@pytest.mark.parametrize("m", MODES + [CALIBRATED], ids=lambda m: m.name)
def test_forward_grid_through_45_and_90_degrees(m):
    g = np.radians(np.arange(-180.0, 180.1, 7.5))
    B, A = (x.ravel() for x in np.meshgrid(g, g))
    los, rot = _array_forward(m, B, A)
    for i in range(B.size):
        s, r = S.forward(m, float(B[i]), float(A[i]))
        assert_same(s, los[i], what=f"los at {B[i]}, {A[i]}")
        assert_same([r], [rot[i]], what=f"rotation at {B[i]}, {A[i]}")


def test_forward_nan_and_inf_poses_give_the_array_paths_nan():
    m = Mirror.x45()  # n_x does not depend on β here: NaN must come through n_y, n_z as in numpy
    for b, a in [(math.nan, 0.1), (0.1, math.nan), (math.inf, 0.0), (0.0, -math.inf)]:
        los, rot = _array_forward(m, b, a)
        s, r = S.forward(m, b, a)
        assert_same(s, los)
        assert_same([r], [rot])


def test_forward_accepts_ints_and_numpy_floats_and_refuses_the_rest():
    m = Mirror.planar()
    assert S.forward_los(m, 0, 0) == S.forward_los(m, 0.0, 0.0)
    assert S.forward_los(m, np.float64(0.1), 0.2) == S.forward_los(m, 0.1, 0.2)
    from bench.model import ModelInputError
    for bad in ("0.1", 1j, True, [0.1]):
        with pytest.raises(ModelInputError):
            S.forward_los(m, bad, 0.0)


# -- LOS from scan angles --------------------------------------------------------------------------

@given(angles, angles)
@settings(max_examples=400, deadline=None)
def test_los_from_scan_angles_matches(ew, ns):
    with np.errstate(all="ignore"):
        want = los_from_scan_angles(ew, ns)
    assert_same(S.los_from_scan_angles(ew, ns), want)


# -- pointing error --------------------------------------------------------------------------------

components = st.one_of(
    st.floats(-1.0, 1.0), st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1.0, -1.0, 1e-200, -1e-200, 1e200, 5e-324, 1.7e308, math.inf, math.nan]))
vec = st.tuples(components, components, components)
scales = st.sampled_from([1.0, 1e-200, 1e200, 3.0, 5e-324 * 2**60, 2.0**-1000, 2.0**1000])


def _array_pe(a, b):
    with np.errstate(all="ignore"):
        e = pointing_error(np.array(a, float), np.array(b, float))
    return [e.total, e.ew, e.ns]


@given(vec, vec)
@settings(max_examples=500, deadline=None)
def test_pointing_error_matches_on_any_vectors(a, b):
    assert_same(S.pointing_error(a, b), _array_pe(a, b))


@given(angles, angles, st.floats(-1e-3, 1e-3), st.floats(-1e-3, 1e-3), scales, scales,
       st.booleans())
@settings(max_examples=500, deadline=None)
def test_pointing_error_matches_near_parallel_and_at_any_length(ew, ns, dew, dns, ka, kb, flip):
    with np.errstate(all="ignore"):
        a = los_from_scan_angles(ew, ns)
        b = los_from_scan_angles(ew + dew, ns + dns)
    assume(np.all(np.isfinite(a)) and np.all(np.isfinite(b)))
    if flip:
        b = -b  # antiparallel: total near π
    with np.errstate(all="ignore"):
        a, b = tuple((a * ka).tolist()), tuple((b * kb).tolist())
    assert_same(S.pointing_error(a, b), _array_pe(a, b))


def test_pointing_error_extremes():
    unit = (0.1, -1.0, 0.2)
    cases = [((0.0, 0.0, 0.0), unit), (unit, (0.0, 0.0, 0.0)), (unit, unit),
             ((1.0, 0.0, 0.0), (1.0, 0.0, 0.0)), ((0.0, 0.0, 1.0), unit), ((1.0, 0.0, 1.0), unit),
             ((math.inf, 1.0, 0.0), unit), ((math.inf, -math.inf, 0.0), unit), ((math.nan, 1.0, 0.0), unit),
             ((1e-320, -1e-320, 0.0), unit), ((1e300, -1e300, 1e300), unit),
             ((0.0, -0.0, 0.0), (0.0, -1.0, 0.0)), ((-0.0, -1.0, 0.0), (0.0, -1.0, -0.0))]
    for a, b in cases:
        assert_same(S.pointing_error(a, b), _array_pe(a, b), what=f"{a} vs {b}")


# -- the Earth -------------------------------------------------------------------------------------

LIMB = math.asin(6378137.0 / 42164160.0)  # the equatorial limb's angle from nadir (8.70°)


def _rotation(roll, pitch, yaw):
    def R(axis, t):
        c, s = math.cos(t), math.sin(t)
        i, j = [k for k in range(3) if k != axis]
        M = np.eye(3)
        M[i, i], M[i, j], M[j, i], M[j, j] = c, -s, s, c
        return M
    return R(0, roll) @ R(1, pitch) @ R(2, yaw)


DEFAULT = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
GENERAL = tuple(tuple(r) for r in (_rotation(0.01, -0.02, 0.03) @ DEFAULT).tolist())


def _array_earth(los, sub_lon, mounting):
    with np.errstate(all="ignore"):
        return earth_point(np.array(los, float), sub_lon, mounting)


disk_angle = st.one_of(st.floats(-0.16, 0.16), st.floats(-HALF_PI + 1e-9, HALF_PI - 1e-9),
                       st.floats(-1e-7, 1e-7).map(lambda d: LIMB + d),
                       st.floats(-1e-7, 1e-7).map(lambda d: -LIMB + d))
sub_lons = st.one_of(st.floats(-math.pi, math.pi), st.sampled_from([0.0, math.pi, -math.pi, 1.8274, 100.0]))


@given(disk_angle, disk_angle, sub_lons, scales)
@settings(max_examples=400, deadline=None)
def test_earth_point_matches_on_the_default_mounting(ew, ns, sub_lon, k):
    s = los_from_scan_angles(ew, ns) * k
    los = tuple(s.tolist())
    for mounting in (None, DEFAULT):
        assert_same(S.earth_point(los, sub_lon, mounting), _array_earth(los, sub_lon, mounting))


@given(st.floats(-0.15, 0.15), st.floats(-0.15, 0.15), sub_lons, scales)
@settings(max_examples=300, deadline=None)
def test_earth_point_matches_on_a_rotated_mounting(ew, ns, sub_lon, k):
    los = tuple((los_from_scan_angles(ew, ns) * k).tolist())
    assert_same(S.earth_point(los, sub_lon, GENERAL), _array_earth(los, sub_lon, GENERAL),
                base=EARTH_TOL_GENERAL)


@given(vec, sub_lons)
@settings(max_examples=300, deadline=None)
def test_earth_point_on_any_vector(v, sub_lon):
    assert_same(S.earth_point(v, sub_lon), _array_earth(v, sub_lon, None))


def test_earth_point_refuses_what_the_array_path_refuses():
    from bench.model import ModelInputError
    los = (0.0, -1.0, 0.0)
    for bad in (math.nan, math.inf, "1", True):
        with pytest.raises(ModelInputError):
            S.earth_point(los, bad)
    for bad in ([[1, 0, 0], [0, 1, 0], [0, 0, 2]], [[1, 0], [0, 1]], -DEFAULT):
        with pytest.raises(ModelInputError):
            S.earth_point(los, 0.0, bad)
    with pytest.raises(ModelInputError):
        S.earth_point((1.0, 2.0), 0.0)


def test_libm_functions_equal_numpys_on_this_build():
    """The premise of the bound: math's and libm's functions are numpy's float64 ufuncs here
    (a numpy built with its own SIMD sin/cos, as on AVX-512, may differ by an ulp or two: the
    bound tests above still judge the scalar path there)."""
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-4, 4, 5000), rng.uniform(-4, 4, 5000)
    big = rng.uniform(-5e7, 5e7, 5000)
    assert [math.sin(v) for v in x] == np.sin(x).tolist()
    assert [math.cos(v) for v in x] == np.cos(x).tolist()
    assert [math.atan2(u, v) for u, v in zip(x, y)] == np.arctan2(x, y).tolist()
    assert [math.asin(v / 4) for v in x] == np.arcsin(x / 4).tolist()
    assert [math.sqrt(abs(v)) for v in x] == np.sqrt(abs(x)).tolist()
    assert [S._hypot(u, v) for u, v in zip(big, x * 1e7)] == np.hypot(big, x * 1e7).tolist()


def test_the_model_package_imports_nothing_else_of_bench():
    """The numerics stay in bench.model, which imports nothing of the rest of bench (the
    scalar path included)."""
    import ast
    from pathlib import Path

    import bench.model
    for path in Path(bench.model.__file__).parent.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else [])
            for name in names:
                assert not (name == "bench" or name.startswith("bench.")) or name.startswith("bench.model"), \
                    f"{path.name} imports {name}"
