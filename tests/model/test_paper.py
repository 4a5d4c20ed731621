"""The paper's §2 closed forms against an independent matrix product P = C M Cᵀ (eqs. 1-5),
and against bench.model: each verdict in bench.model.paper.CLOSED_FORMS is proved here."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bench.model import paper
from bench.model import Mirror

S2 = math.sqrt(0.5)
AXES = {"planar": (-S2, S2, 0.0), "y45": (0.0, 1.0, 0.0), "x45": (1.0, 0.0, 0.0)}
M = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # the paper's M, eq. (1)
LIM = math.radians(20.0)


def rot_axis(q, beta):
    """Rotation about unit q by beta: cos I + sin [q]x + (1 - cos) q qᵀ; (..., 3, 3)."""
    q = np.asarray(q, float)
    K = np.array([[0, -q[2], q[1]], [q[2], 0, -q[0]], [-q[1], q[0], 0]])
    b = np.asarray(beta, float)[..., None, None]
    return np.cos(b) * np.eye(3) + np.sin(b) * K + (1 - np.cos(b)) * np.outer(q, q)


def rot_z(alpha):
    """Eq. (5): rotation about z by alpha; (..., 3, 3)."""
    a = np.asarray(alpha, float)
    c, s, o, z = np.cos(a), np.sin(a), np.ones_like(a), np.zeros_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(a.shape + (3, 3))


def matrix_model(mode, beta, alpha):
    """docs/architecture.md §3 quantities from P = C M Cᵀ, C = C_Q(β) C_z(α), by plain 3x3 products."""
    C = rot_axis(AXES[mode], beta) @ rot_z(alpha)
    P = np.einsum("...ij,jk,...lk->...il", C, M, C)
    s, v = P[..., :, 0], P[..., :, 1]
    return {
        "cq": rot_axis(AXES[mode], beta),
        "los_x": s[..., 0], "los_y": s[..., 1], "los_z": s[..., 2],
        "trace_x": s[..., 0] / -s[..., 1], "trace_z": s[..., 2] / -s[..., 1],
        "tan_ew": s[..., 0] / -s[..., 1], "tan_ns": s[..., 2] / -s[..., 1],
        "tan_rotation": v[..., 2] / -v[..., 0],
        "ew": np.arctan2(s[..., 0], -s[..., 1]), "ns": np.arctan2(s[..., 2], -s[..., 1]),
        "rotation": np.arctan2(v[..., 2], -v[..., 0]), "los": s,
    }


@pytest.fixture(scope="module")
def points():
    rng = np.random.default_rng(20260512)
    b = rng.uniform(-LIM, LIM, 2000)
    a = rng.uniform(-LIM, LIM, 2000)
    # include the axes and the corners of the ±20° square
    b = np.concatenate([b, [0.0, LIM, -LIM, 0.0, 0.0, LIM, -LIM]])
    a = np.concatenate([a, [0.0, 0.0, 0.0, LIM, -LIM, LIM, -LIM]])
    return b, a


def _pose(cf, points):
    b, a = points
    return (b, np.zeros_like(a)) if cf.alpha_zero else (b, a)


def test_matrix_model_at_rest_and_documented_example():
    q = matrix_model("x45", 0.0, 0.0)
    assert np.allclose(q["los"], [0.0, -1.0, 0.0], atol=1e-15)
    q = matrix_model("x45", math.radians(10.5), 0.0)  # docs/architecture.md §3: ns = -10.5°
    assert math.degrees(q["ns"]) == pytest.approx(-10.5, abs=1e-12)


@pytest.mark.parametrize("cf", paper.CLOSED_FORMS, ids=lambda cf: cf.key)
def test_closed_form_verdict(cf, points):
    b, a = _pose(cf, points)
    want = matrix_model(cf.mode, b, a)[cf.quantity]
    ref = np.asarray(cf.reference(b, a))
    scale = np.maximum(1.0, np.abs(want))
    assert np.max(np.abs(ref - cf.sign * want) / scale) < 1e-12, cf.key
    with np.errstate(invalid="ignore", divide="ignore"):  # printed planar tan β′ is 0/0 at β = 0
        printed = np.asarray(cf.printed(b, a))
    printed_err = np.nanmax(np.abs(printed - cf.sign * want) / scale)
    if cf.verdict == paper.ERROR:
        assert cf.corrected is not None and cf.corrected_text
        assert printed_err > 1e-3, f"{cf.key} is called an error but agrees ({printed_err:.1e})"
    else:
        assert cf.corrected is None
        assert printed_err < 1e-12
        # the sign stated is the only one that works (away from the α = 0 / β = 0 zeros)
        assert np.max(np.abs(printed + cf.sign * want)) > 1e-3
        assert cf.sign == (1 if cf.verdict == paper.AGREES else -1)


@pytest.mark.parametrize("cf", [cf for cf in paper.CLOSED_FORMS if cf.quantity != "cq"], ids=lambda cf: cf.key)
def test_closed_form_verdict_against_bench_model(cf, points):
    b, a = _pose(cf, points)
    f = Mirror.named(cf.mode).forward(b, a)
    los = np.asarray(f.los)
    want = {"los_x": los[:, 0], "los_y": los[:, 1], "los_z": los[:, 2], "trace_x": f.trace_x,
            "trace_z": f.trace_z, "tan_ew": np.tan(f.ew), "tan_ns": np.tan(f.ns),
            "tan_rotation": np.tan(f.rotation)}[cf.quantity]
    want = np.asarray(want)
    assert np.max(np.abs(np.asarray(cf.reference(b, a)) - cf.sign * want) / np.maximum(1.0, np.abs(want))) < 1e-12


def test_every_closed_form_of_section_2_is_covered():
    keys = {cf.key for cf in paper.CLOSED_FORMS}
    for mode in paper.MODES:
        for q in ("cq", "trace_x", "trace_z", "tan_beta_p", "tan_alpha_p", "tan_delta"):
            assert f"{mode}.{q}" in keys
    assert {"planar.tan_delta.alpha0", "x45.tan_delta.alpha0", "planar.los_x"} <= keys
    errors = {cf.key for cf in paper.CLOSED_FORMS if cf.verdict == paper.ERROR}
    assert errors == {"eq4.planar", "eq4.x45", "planar.cq", "planar.tan_beta_p", "planar.tan_alpha_p",
                      "planar.tan_delta", "y45.trace_z", "y45.tan_beta_p"}


def test_eq4_as_printed_is_not_a_rotation_but_corrected_is_and_gives_the_section_2_matrices():
    b = np.linspace(-LIM, LIM, 41)
    eye = np.broadcast_to(np.eye(3), (b.size, 3, 3))
    for mode in paper.MODES:
        R = paper.eq4_corrected(paper.OUTER_AXIS[mode], b)
        assert np.max(np.abs(R @ np.swapaxes(R, -1, -2) - eye)) < 1e-15
        assert np.max(np.abs(R - rot_axis(AXES[mode], b))) < 1e-15
        printed = paper.eq4_printed(paper.OUTER_AXIS[mode], b)
        dev = np.max(np.abs(printed @ np.swapaxes(printed, -1, -2) - eye))
        # the P_x/P_z typo bites wherever P_x != P_z: planar and x45, not y45
        assert (dev > 1e-2) if mode != "y45" else (dev < 1e-15)
    assert np.max(np.abs(paper.planar_cq_corrected(b) - rot_axis(AXES["planar"], b))) < 1e-15
    assert np.max(np.abs(paper.x45_cq_printed(b) - rot_axis(AXES["x45"], b))) < 1e-15


@pytest.mark.parametrize("mode", paper.MODES)
def test_corrected_closed_forms_equal_bench_model(mode, points):
    b, a = points
    ew, ns, rot = paper.closed_form_forward(mode, b, a)
    f = Mirror.named(mode).forward(b, a)
    ref = matrix_model(mode, b, a)
    for got, name in ((ew, "ew"), (ns, "ns"), (rot, "rotation")):
        assert np.max(np.abs(got - ref[name])) < 1e-12, name
        assert np.max(np.abs(np.asarray(getattr(f, name)) - ref[name])) < 1e-12, name
    assert np.max(np.abs(np.asarray(f.los) - ref["los"])) < 1e-12
    assert np.max(np.abs(np.asarray(f.trace_x) - ref["trace_x"])) < 1e-12
    assert np.max(np.abs(np.asarray(f.trace_z) - ref["trace_z"])) < 1e-12


def test_special_cases_quoted_in_the_text():
    b = np.linspace(-LIM, LIM, 101)
    # planar, α = 0: rotation = ns = atan(√2 tan β); y45: rotation = β at every α; x45: ns = -β
    q = matrix_model("planar", b, 0.0)
    assert np.max(np.abs(q["rotation"] - np.arctan(math.sqrt(2) * np.tan(b)))) < 1e-14
    assert np.max(np.abs(q["rotation"] - q["ns"])) < 1e-14
    # the report's 1:2 check: at α = 0, tan ns = sin β for y45; at β = 0, ew = 2α in every mode
    assert np.max(np.abs(np.tan(matrix_model("y45", b, 0.0)["ns"]) - np.sin(b))) < 1e-14
    for mode in paper.MODES:
        assert np.max(np.abs(matrix_model(mode, 0.0, b)["ew"] - 2 * b)) < 1e-14
    for a in (-0.3, 0.0, 0.2):
        assert np.max(np.abs(matrix_model("y45", b, a)["rotation"] - b)) < 1e-14
        assert np.max(np.abs(matrix_model("x45", b, a)["ns"] + b)) < 1e-14
    # planar: δ(β, α) = ns(β, -α), the identity behind Table 1's planar δ
    aa = np.linspace(-LIM, LIM, 101)
    assert np.max(np.abs(matrix_model("planar", b, aa)["rotation"] - matrix_model("planar", b, -aa)["ns"])) < 1e-14


def test_image_rotation_depends_on_the_line_of_sight_only():
    rng = np.random.default_rng(7)
    ew = np.radians(rng.uniform(-11.5, 11.5, 500))
    ns = np.radians(rng.uniform(-10.5, 10.5, 500))
    rots = []
    for mode in paper.MODES:
        b, a = Mirror.named(mode).inverse(ew, ns)
        rots.append(matrix_model(mode, b, a)["rotation"])
    assert np.max(np.abs(rots[0] - rots[1])) < 1e-12
    assert np.max(np.abs(rots[0] - rots[2])) < 1e-12
    # ... and that rotation is not trivially zero
    assert np.max(np.abs(rots[0])) > math.radians(11)


def test_closed_form_inverse_round_trips():
    for mode in paper.MODES:
        for ew, ns in ((11.5, 10.5), (-11.5, 10.5), (0.0, -10.5), (3.0, 0.0)):
            b, a = paper.closed_form_inverse(mode, math.radians(ew), math.radians(ns))
            q = matrix_model(mode, b, a)
            assert math.degrees(q["ew"]) == pytest.approx(ew, abs=1e-11)
            assert math.degrees(q["ns"]) == pytest.approx(ns, abs=1e-11)
            bm, am = Mirror.named(mode).inverse(math.radians(ew), math.radians(ns))
            assert (b, a) == pytest.approx((float(bm), float(am)), abs=1e-12)


def test_closed_forms_report_lists_every_verdict():
    text = paper.closed_forms_report()
    flat = " ".join(text.split())
    for cf in paper.CLOSED_FORMS:
        assert f"[{cf.verdict}] {cf.key} " in flat
        if cf.corrected_text:
            assert " ".join(f"corrected: {cf.corrected_text}".split()) in flat
    assert sum(1 for cf in paper.CLOSED_FORMS if cf.verdict == paper.ERROR) == text.count("[error]") == 8
    assert all(" ".join(e.split()) in flat for e in paper.TEXT_ERRATA)
