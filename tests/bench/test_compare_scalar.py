"""compare_frame runs on the model's scalar path: its dict must be the array path's
(compare_frame_array), same keys in the same order, same values.

Bound: on the default mounting the values are equal to the last bit on this build except
for a possible last-bit rounding where numpy sums three products through einsum (see
tests/model/test_scalar.py): 1e-15 rad, i.e. 1e-9 µrad in the error columns, 1e-15 in LOS
components, 1e-9 km in ground errors (1e-15 rad times a few thousand km). On a rotated
mounting the array path's Earth points run through BLAS (fused multiply-adds): 1e-13 rad
there, so 1e-6 km (measured: 1.4e-11 km).
"""
import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.analysis import compare
from bench.analysis.compare import compare_frame, compare_frame_array
from bench.model import Mirror

MODES = [Mirror.planar(), Mirror.y45(), Mirror.x45(),
         Mirror.planar().perturbed(outer_tilt=(1.2e-3, -2.1e-3), inner_tilt=(3e-4, 9e-4),
                                   normal_tilt=(-2e-3, 5e-4), beta0=0.013, alpha0=-0.021),
         Mirror.x45().perturbed(outer_tilt=(-4e-4, 1e-3), normal_tilt=(1e-3, 0.0), alpha0=0.004)]
DEFAULT = ((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.0, -1.0, 0.0))


def _rotated():
    from bench.scene.config import mounting_matrix
    return mounting_matrix(0.01, -0.02, 0.03)


def _close(key, got, want, general_mounting):
    if want is None or got is None:
        return got is None and want is None
    if math.isnan(want) or math.isnan(got):
        return math.isnan(want) and math.isnan(got)
    if key.endswith("_km"):
        tol = 1e-6 if general_mounting else 1e-9
    elif key.endswith("_urad"):
        tol = 1e-9 + 4e6 * math.ulp(max(abs(got), abs(want)) / 1e6)
    else:
        tol = max(1e-15, 4 * math.ulp(max(abs(got), abs(want))))
    return abs(got - want) <= tol


def assert_same_frame(got, want, general_mounting=False):
    assert list(got) == list(want)  # same keys, same order
    for k in want:
        assert type(got[k]) is type(want[k]), (k, got[k], want[k])
        assert _close(k, got[k], want[k], general_mounting), (k, got[k], want[k])


small = st.floats(-0.2, 0.2)
noise = st.floats(-1e-3, 1e-3)


@given(st.sampled_from(MODES), small, small, noise, noise, noise, noise,
       st.one_of(st.none(), st.tuples(small, small)),
       st.one_of(st.none(), st.floats(-math.pi, math.pi)),
       st.sampled_from([None, DEFAULT, "rotated"]),
       st.one_of(st.just((0.0, 0.0)), st.tuples(noise, noise)))
@settings(max_examples=400, deadline=None)
def test_compare_frame_equals_the_array_path(m, b, a, db, da, dew, dns, truth, sub_lon, mounting, emc):
    if mounting == "rotated":
        mounting = _rotated()
    fw = m.forward(b, a)
    kw = dict(target_ew=float(fw.ew) + dew, target_ns=float(fw.ns) + dns, cmd_beta=b, cmd_alpha=a,
              enc_beta=b + db, enc_alpha=a + da, truth=truth, sub_lon=sub_lon, mounting=mounting,
              encoder_minus_commanded=emc)
    with np.errstate(all="ignore"):
        want = compare_frame_array(m, **kw)
    assert_same_frame(compare_frame(m, **kw), want, general_mounting=mounting not in (None, DEFAULT))


@given(st.sampled_from(MODES), st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi),
       st.one_of(st.floats(-math.pi, math.pi), st.sampled_from([math.pi / 2, -math.pi / 2, 1.5707963])),
       st.one_of(st.floats(-math.pi, math.pi), st.sampled_from([math.pi / 2, -math.pi / 2, math.nan])),
       st.booleans(), st.booleans())
@settings(max_examples=300, deadline=None)
def test_compare_frame_extremes_equal_the_array_path(m, b, a, ew, ns, with_truth, ground):
    # poses anywhere (grazing, behind the target plane), targets near ±90° or NaN, Earth missed
    kw = dict(target_ew=ew, target_ns=ns, cmd_beta=b, cmd_alpha=a, enc_beta=b, enc_alpha=-a,
              truth=(ns, ew) if with_truth else None, sub_lon=0.5 if ground else None)
    with np.errstate(all="ignore"):
        want = compare_frame_array(m, **kw)
    assert_same_frame(compare_frame(m, **kw), want)


def test_default_mounting_frames_are_bit_identical_here():
    """On the default mounting (the simulated rig's) every value is the array path's, bit for
    bit, on this build; over many frames of every mode."""
    rng = np.random.default_rng(1)
    differing = []
    for m in MODES:
        for i in range(300):
            b, a = rng.uniform(-0.15, 0.15, 2)
            fw = m.forward(b, a)
            kw = dict(target_ew=float(fw.ew), target_ns=float(fw.ns), cmd_beta=b, cmd_alpha=a,
                      enc_beta=b + rng.normal() * 1e-5, enc_alpha=a + rng.normal() * 1e-5,
                      truth=(float(fw.ew) + 1e-6, float(fw.ns) - 2e-6) if i % 2 else None,
                      sub_lon=1.8 if i % 3 else None, encoder_minus_commanded=(1e-4, -2e-4) if i % 5 == 0 else (0.0, 0.0))
            x, y = compare_frame(m, **kw), compare_frame_array(m, **kw)
            differing += [k for k in y if x[k] != y[k] and not (x[k] is None and y[k] is None)]
    assert differing == []


def test_non_float_inputs_take_the_array_path(monkeypatch):
    m = MODES[0]
    seen = []
    real = compare.compare_frame_array
    monkeypatch.setattr(compare, "compare_frame_array", lambda *a, **k: seen.append(1) or real(*a, **k))
    kw = dict(target_ew=0.01, target_ns=0.02, cmd_beta=0.0, cmd_alpha=0.0, enc_beta=0.0, enc_alpha=0.0)
    compare_frame(m, **kw)
    assert seen == []
    compare_frame(m, **{**kw, "enc_beta": np.float32(0.0)})
    assert seen == [1]
