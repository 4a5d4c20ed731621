"""The seed paper's closed forms (its §2), each checked against the matrix model.

The paper (``seed/scan-mirror-imaging-paper.md``) derives, for each of its three mirror modes,
closed forms for the optical-axis trace, the optical scan angles and the image rotation from
its matrix form (eqs. 1-5). The matrix form is authoritative (docs/architecture.md §3); the closed forms
carry typesetting/OCR errors. This module holds:

- every closed form of §2 *as printed* (vectorised, radians in, plain values out),
- the verdict on each (agrees / agrees up to the paper's sign / error) with the corrected
  expression where it is wrong (``CLOSED_FORMS``; ``tests/model/test_paper.py`` proves each),
- the corrected forms as a forward model and its inverse (what :mod:`bench.model.paper.table`
  reconstructs Table 1 with), and ``closed_forms_report()``.

Angles are radians in the API, degrees only in the report. Conventions are docs/architecture.md §3:
``s = P e_x``, trace on ``y = -1``, ``ew = atan2(s_x, -s_y)``, ``ns = atan2(s_z, -s_y)``,
``rotation = atan2(v_z, -v_x)`` with ``v = P e_y``.
"""
from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass
from typing import Callable

import numpy as np

__all__ = ["SQ2", "AGREES", "AGREES_UP_TO_SIGN", "ERROR", "MODES", "WIDTH", "OUTER_AXIS",
           "eq4_printed", "eq4_corrected", "planar_cq_printed", "planar_cq_corrected",
           "y45_cq_printed", "x45_cq_printed", "planar_los_x", "planar_los_y", "planar_los_z",
           "planar_trace_x", "planar_trace_z", "planar_tan_beta_p_printed",
           "planar_tan_beta_p_corrected", "planar_tan_alpha_p_printed",
           "planar_tan_alpha_p_corrected", "planar_tan_delta_printed",
           "planar_tan_delta_corrected", "planar_tan_delta_alpha0", "y45_trace_x",
           "y45_trace_z_printed", "y45_trace_z_corrected", "y45_tan_beta_p_printed",
           "y45_tan_beta_p_corrected", "y45_tan_alpha_p", "y45_tan_delta", "x45_trace_x",
           "x45_trace_z", "x45_tan_beta_p", "x45_tan_alpha_p", "x45_tan_delta",
           "x45_tan_delta_alpha0", "ClosedForm", "CLOSED_FORMS", "TEXT_ERRATA", "closed_form",
           "closed_form_vectors", "closed_form_forward", "solve_pose", "closed_form_inverse",
           "closed_forms_report"]

SQ2 = math.sqrt(2.0) / 2.0  # the paper's "√2/2"

# verdicts
AGREES = "agrees"
AGREES_UP_TO_SIGN = "agrees up to sign"
ERROR = "error"

MODES = ("planar", "y45", "x45")
WIDTH = 110  # report line width
# the paper's outer axes Q (docs/architecture.md §3)
OUTER_AXIS = {
    "planar": np.array([-SQ2, SQ2, 0.0]),
    "y45": np.array([0.0, 1.0, 0.0]),
    "x45": np.array([1.0, 0.0, 0.0]),
}


def _sc(beta, alpha):
    b = np.asarray(beta, dtype=float)
    a = np.asarray(alpha, dtype=float)
    return np.sin(b), np.cos(b), np.sin(a), np.cos(a), np.sin(2 * a), np.cos(2 * a)


def _stack_matrix(rows):
    """3x3 nested list of broadcastable arrays -> array of shape (..., 3, 3)."""
    flat = np.broadcast_arrays(*[np.asarray(e, dtype=float) for row in rows for e in row])
    return np.stack(flat, axis=-1).reshape(flat[0].shape + (3, 3))


# ---------------------------------------------------------------------------------------------
# Matrices of §1-§2 as printed and corrected
# ---------------------------------------------------------------------------------------------

def eq4_printed(q, beta):
    """Eq. (4) as printed: rotation matrix about unit axis ``q`` by ``beta``; shape (..., 3, 3).

    Entries (1,2) and (2,1) carry ``P_x sin β`` where a rotation has ``P_z sin β``."""
    px, py, pz = (float(c) for c in q)
    b = np.asarray(beta, dtype=float)
    c, s, h = np.cos(b), np.sin(b), 2 * np.sin(b / 2) ** 2
    return _stack_matrix([
        [c + px * px * h, -px * s + px * py * h, py * s + px * pz * h],
        [px * s + px * py * h, c + py * py * h, -px * s + py * pz * h],
        [-py * s + px * pz * h, px * s + py * pz * h, c + pz * pz * h],
    ])


def eq4_corrected(q, beta):
    """Eq. (4) corrected (Rodrigues): rotation about unit axis ``q`` by ``beta``; (..., 3, 3)."""
    px, py, pz = (float(c) for c in q)
    b = np.asarray(beta, dtype=float)
    c, s, h = np.cos(b), np.sin(b), 2 * np.sin(b / 2) ** 2
    return _stack_matrix([
        [c + px * px * h, -pz * s + px * py * h, py * s + px * pz * h],
        [pz * s + px * py * h, c + py * py * h, -px * s + py * pz * h],
        [-py * s + px * pz * h, px * s + py * pz * h, c + pz * pz * h],
    ])


def planar_cq_printed(beta, alpha=0.0):
    """§2.1 C_Q of the planar mirror as printed (entry (1,1) reads ``cos β + sin(1/2)²``)."""
    b = np.asarray(beta, dtype=float)
    c, s, h = np.cos(b), np.sin(b), np.sin(b / 2) ** 2
    return _stack_matrix([
        [c + np.sin(0.5) ** 2 + 0 * b, -h, SQ2 * s],
        [-h, c + h, SQ2 * s],
        [-SQ2 * s, -SQ2 * s, c],
    ])


def planar_cq_corrected(beta, alpha=0.0):
    """§2.1 C_Q corrected: entry (1,1) is ``cos β + sin(β/2)²``."""
    b = np.asarray(beta, dtype=float)
    c, s, h = np.cos(b), np.sin(b), np.sin(b / 2) ** 2
    return _stack_matrix([[c + h, -h, SQ2 * s], [-h, c + h, SQ2 * s], [-SQ2 * s, -SQ2 * s, c]])


def y45_cq_printed(beta, alpha=0.0):
    """§2.2.1 C_Q (rotation about y) as printed."""
    b = np.asarray(beta, dtype=float)
    c, s, z = np.cos(b), np.sin(b), 0 * b
    return _stack_matrix([[c, z, s], [z, z + 1, z], [-s, z, c]])


def x45_cq_printed(beta, alpha=0.0):
    """§2.2.2 C_Q (rotation about x) as printed."""
    b = np.asarray(beta, dtype=float)
    c, s, z = np.cos(b), np.sin(b), 0 * b
    return _stack_matrix([[z + 1, z, z], [z, c, -s], [z, s, c]])


# ---------------------------------------------------------------------------------------------
# §2.1 planar mirror, as printed
# ---------------------------------------------------------------------------------------------

def planar_los_x(beta, alpha):
    """§2.1 x' = sin2α cosβ + cos²α sin²β (line of sight, x)."""
    sb, cb, sa, ca, s2a, c2a = _sc(beta, alpha)
    return s2a * cb + ca**2 * sb**2


def planar_los_y(beta, alpha):
    """§2.1 y' = sin²β cos²α − cos2α (line of sight, y)."""
    sb, cb, sa, ca, s2a, c2a = _sc(beta, alpha)
    return sb**2 * ca**2 - c2a


def planar_los_z(beta, alpha):
    """§2.1 z' = √2/2 sin2β cos²α − √2/2 sin2α sinβ (line of sight, z)."""
    sb, cb, sa, ca, s2a, c2a = _sc(beta, alpha)
    return SQ2 * np.sin(2 * np.asarray(beta, float)) * ca**2 - SQ2 * s2a * sb


def planar_trace_x(beta, alpha):
    """§2.1 trace x = x' / (−sin²β cos²α + cos2α)."""
    sb, cb, sa, ca, s2a, c2a = _sc(beta, alpha)
    return (s2a * cb + ca**2 * sb**2) / (-(sb**2) * ca**2 + c2a)


def planar_trace_z(beta, alpha):
    """§2.1 trace z = z' / (−sin²β cos²α + cos2α)."""
    sb, cb, sa, ca, s2a, c2a = _sc(beta, alpha)
    return planar_los_z(beta, alpha) / (-(sb**2) * ca**2 + c2a)


def planar_tan_beta_p_printed(beta, alpha):
    """§2.1 tan β′ as printed: z' / (sin²β · cos²α · cos2α) — a product where a difference belongs."""
    sb, cb, sa, ca, s2a, c2a = _sc(beta, alpha)
    return planar_los_z(beta, alpha) / (sb**2 * ca**2 * c2a)


def planar_tan_beta_p_corrected(beta, alpha):
    """§2.1 tan β′ corrected: z' / (sin²β cos²α − cos2α) = −tan ns."""
    return planar_los_z(beta, alpha) / planar_los_y(beta, alpha)


def planar_tan_alpha_p_printed(beta, alpha):
    """§2.1 tan α′ as printed: (sin2α cos²β + cos²α sin²β) / (sin²β cos²α − cos2α)."""
    sb, cb, sa, ca, s2a, c2a = _sc(beta, alpha)
    return (s2a * cb**2 + ca**2 * sb**2) / (sb**2 * ca**2 - c2a)


def planar_tan_alpha_p_corrected(beta, alpha):
    """§2.1 tan α′ corrected: (sin2α cosβ + cos²α sin²β) / (sin²β cos²α − cos2α) = −tan ew."""
    return planar_los_x(beta, alpha) / planar_los_y(beta, alpha)


def planar_tan_delta_printed(beta, alpha):
    """§2.1 tan δ as printed: (√2/2 sin2β sin²β + √2/2 sin2β cos²α) / (sin²β cos²α − cos2α)."""
    sb, cb, sa, ca, s2a, c2a = _sc(beta, alpha)
    s2b = np.sin(2 * np.asarray(beta, float))
    return (SQ2 * s2b * sb**2 + SQ2 * s2b * ca**2) / (sb**2 * ca**2 - c2a)


def planar_tan_delta_corrected(beta, alpha):
    """§2.1 tan δ corrected: (√2/2 sin2α sinβ + √2/2 sin2β cos²α) / (sin²β cos²α − cos2α)."""
    sb, cb, sa, ca, s2a, c2a = _sc(beta, alpha)
    s2b = np.sin(2 * np.asarray(beta, float))
    return (SQ2 * s2a * sb + SQ2 * s2b * ca**2) / (sb**2 * ca**2 - c2a)


def planar_tan_delta_alpha0(beta, alpha=0.0):
    """§2.1 special case α = 0: tan δ = −√2 tan β."""
    return -math.sqrt(2.0) * np.tan(np.asarray(beta, float))


# ---------------------------------------------------------------------------------------------
# §2.2.1 45° mirror, N/S about y, as printed
# ---------------------------------------------------------------------------------------------

def y45_trace_x(beta, alpha):
    """§2.2.1 x(α) = (cos²β sin2α + sin²β) / (cosβ cos2α)."""
    sb, cb, sa, ca, s2a, c2a = _sc(beta, alpha)
    return (cb**2 * s2a + sb**2) / (cb * c2a)


def y45_trace_z_printed(beta, alpha):
    """§2.2.1 z(α) as printed: (−sin2α sinβ + sinβ cosβ) / (cosβ cos2α)."""
    sb, cb, sa, ca, s2a, c2a = _sc(beta, alpha)
    return (-s2a * sb + sb * cb) / (cb * c2a)


def y45_trace_z_corrected(beta, alpha):
    """§2.2.1 z(α) corrected: (−sin2α sinβ cosβ + sinβ cosβ) / (cosβ cos2α) = sinβ (1 − sin2α) / cos2α."""
    sb, cb, sa, ca, s2a, c2a = _sc(beta, alpha)
    return (-s2a * sb * cb + sb * cb) / (cb * c2a)


def y45_tan_beta_p_printed(beta, alpha):
    """§2.2.1 tan β′ as printed: (−sin2α sinβ + sinβ cosβ) / (−cosβ cos2α)."""
    return -y45_trace_z_printed(beta, alpha)


def y45_tan_beta_p_corrected(beta, alpha):
    """§2.2.1 tan β′ corrected: (−sin2α sinβ cosβ + sinβ cosβ) / (−cosβ cos2α) = −tan ns."""
    return -y45_trace_z_corrected(beta, alpha)


def y45_tan_alpha_p(beta, alpha):
    """§2.2.1 tan α′ = (cos²β sin2α + sin²β) / (−cosβ cos2α)."""
    return -y45_trace_x(beta, alpha)


def y45_tan_delta(beta, alpha=0.0):
    """§2.2.1 tan δ = −tan β (independent of α)."""
    return -np.tan(np.asarray(beta, float)) + 0 * np.asarray(alpha, float)


# ---------------------------------------------------------------------------------------------
# §2.2.2 45° mirror, N/S about x, as printed
# ---------------------------------------------------------------------------------------------

def x45_trace_x(beta, alpha):
    """§2.2.2 x(α) = tan2α / cosβ."""
    return np.tan(2 * np.asarray(alpha, float)) / np.cos(np.asarray(beta, float))


def x45_trace_z(beta, alpha=0.0):
    """§2.2.2 z(α) = −tan β (a straight E/W line)."""
    return -np.tan(np.asarray(beta, float)) + 0 * np.asarray(alpha, float)


def x45_tan_beta_p(beta, alpha=0.0):
    """§2.2.2 tan β′ = tan β."""
    return np.tan(np.asarray(beta, float)) + 0 * np.asarray(alpha, float)


def x45_tan_alpha_p(beta, alpha):
    """§2.2.2 tan α′ = sin2α / (−cos2α cosβ)."""
    sb, cb, sa, ca, s2a, c2a = _sc(beta, alpha)
    return s2a / (-c2a * cb)


def x45_tan_delta(beta, alpha):
    """§2.2.2 tan δ = −(sinβ sin2α + sinβ) / cos2α."""
    sb, cb, sa, ca, s2a, c2a = _sc(beta, alpha)
    return -(sb * s2a + sb) / c2a


def x45_tan_delta_alpha0(beta, alpha=0.0):
    """§2.2.2 special case α = 0: tan δ = −sin β."""
    return -np.sin(np.asarray(beta, float))


# ---------------------------------------------------------------------------------------------
# The verdicts
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ClosedForm:
    """One closed form of the paper and its verdict against the matrix model.

    ``quantity`` names the docs/architecture.md §3 quantity it claims to be: ``cq`` (the rotation matrix
    about Q, (..., 3, 3)), ``los_x|y|z`` (s), ``trace_x|z``, ``tan_ew``, ``tan_ns``,
    ``tan_rotation``. The (corrected, if any) form equals ``sign *`` that quantity;
    ``alpha_zero`` marks special cases that hold at α = 0 only."""

    key: str
    mode: str
    section: str
    quantity: str
    printed_text: str
    printed: Callable
    verdict: str
    sign: int = 1
    corrected_text: str = ""
    corrected: Callable | None = None
    note: str = ""
    alpha_zero: bool = False

    @property
    def reference(self) -> Callable:
        """The form that equals the matrix model (the corrected one for the paper's errors)."""
        return self.corrected if self.corrected is not None else self.printed


_SIGN_EW = "the paper's α′ is −ew (it divides by s_y, not −s_y)"
_SIGN_NS = "the paper's β′ is −ns (it divides by s_y, not −s_y)"
_SIGN_D = "the paper's δ here is −rotation (A'_yz / A'_yx, not A'_yz / −A'_yx)"

CLOSED_FORMS: tuple[ClosedForm, ...] = (
    ClosedForm("eq4.planar", "planar", "1.2 eq. 4", "cq", "C_Q (general), (1,2) = −P_x sinβ + 2P_xP_y sin²(β/2), (2,1) = P_x sinβ + …",
               lambda b, a=0.0: eq4_printed(OUTER_AXIS["planar"], b), ERROR, 1,
               "(1,2) = −P_z sinβ + 2P_xP_y sin²(β/2), (2,1) = P_z sinβ + 2P_xP_y sin²(β/2)",
               lambda b, a=0.0: eq4_corrected(OUTER_AXIS["planar"], b),
               "as printed not a rotation for planar and x45 (P_x ≠ 0); the §2 matrices use the corrected form"),
    ClosedForm("eq4.x45", "x45", "1.2 eq. 4", "cq", "eq. 4 with Q = i",
               lambda b, a=0.0: eq4_printed(OUTER_AXIS["x45"], b), ERROR, 1,
               "eq. 4 corrected with Q = i (the §2.2.2 matrix)",
               lambda b, a=0.0: eq4_corrected(OUTER_AXIS["x45"], b), "same P_x/P_z typo"),
    ClosedForm("planar.cq", "planar", "2.1", "cq", "C_Q, (1,1) = cos(β) + sin(1/2)²", planar_cq_printed, ERROR, 1,
               "(1,1) = cos β + sin(β/2)²", planar_cq_corrected, "OCR lost the β in sin(β/2)"),
    ClosedForm("planar.los_x", "planar", "2.1", "los_x", "x' = sin2α cosβ + cos²α sin²β", planar_los_x, AGREES),
    ClosedForm("planar.los_y", "planar", "2.1", "los_y", "y' = sin²β cos²α − cos2α", planar_los_y, AGREES),
    ClosedForm("planar.los_z", "planar", "2.1", "los_z", "z' = √2/2 sin2β cos²α − √2/2 sin2α sinβ", planar_los_z, AGREES),
    ClosedForm("planar.trace_x", "planar", "2.1", "trace_x", "x = (sin2α cosβ + cos²α sin²β)/(−sin²β cos²α + cos2α)",
               planar_trace_x, AGREES),
    ClosedForm("planar.trace_z", "planar", "2.1", "trace_z",
               "z = (√2/2 sin2β cos²α − √2/2 sin2α sinβ)/(−sin²β cos²α + cos2α)", planar_trace_z, AGREES),
    ClosedForm("planar.tan_beta_p", "planar", "2.1", "tan_ns",
               "tan β′ = (√2/2 sin2β cos²α − √2/2 sin2α sinβ)/(sin²β · cos²α · cos2α)",
               planar_tan_beta_p_printed, ERROR, -1,
               "tan β′ = (√2/2 sin2β cos²α − √2/2 sin2α sinβ)/(sin²β cos²α − cos2α) = −tan ns",
               planar_tan_beta_p_corrected, "denominator: '·' typeset for '−'; " + _SIGN_NS),
    ClosedForm("planar.tan_alpha_p", "planar", "2.1", "tan_ew",
               "tan α′ = (sin2α cos²β + cos²α sin²β)/(sin²β cos²α − cos2α)",
               planar_tan_alpha_p_printed, ERROR, -1,
               "tan α′ = (sin2α cosβ + cos²α sin²β)/(sin²β cos²α − cos2α) = −tan ew",
               planar_tan_alpha_p_corrected, "numerator: cos²β should be cosβ (cf. x'); " + _SIGN_EW),
    ClosedForm("planar.tan_delta", "planar", "2.1", "tan_rotation",
               "tan δ = (√2/2 sin2β sin²β + √2/2 sin2β cos²α)/(sin²β cos²α − cos2α)",
               planar_tan_delta_printed, ERROR, -1,
               "tan δ = (√2/2 sin2α sinβ + √2/2 sin2β cos²α)/(sin²β cos²α − cos2α) = −tan rotation",
               planar_tan_delta_corrected, "numerator: sin2β sin²β should be sin2α sinβ; " + _SIGN_D),
    ClosedForm("planar.tan_delta.alpha0", "planar", "2.1", "tan_rotation", "α = 0: tan δ = −√2 tan β",
               planar_tan_delta_alpha0, AGREES_UP_TO_SIGN, -1, note=_SIGN_D, alpha_zero=True),
    ClosedForm("y45.cq", "y45", "2.2.1", "cq", "C_Q = [[cosβ,0,sinβ],[0,1,0],[−sinβ,0,cosβ]]", y45_cq_printed, AGREES),
    ClosedForm("y45.trace_x", "y45", "2.2.1", "trace_x", "x(α) = (cos²β sin2α + sin²β)/(cosβ cos2α)", y45_trace_x, AGREES),
    ClosedForm("y45.trace_z", "y45", "2.2.1", "trace_z", "z(α) = (−sin2α sinβ + sinβ cosβ)/(cosβ cos2α)",
               y45_trace_z_printed, ERROR, 1,
               "z(α) = (−sin2α sinβ cosβ + sinβ cosβ)/(cosβ cos2α) = sinβ (1 − sin2α)/cos2α",
               y45_trace_z_corrected, "first numerator term lost a factor cosβ"),
    ClosedForm("y45.tan_beta_p", "y45", "2.2.1", "tan_ns", "tan β′ = (−sin2α sinβ + sinβ cosβ)/(−cosβ cos2α)",
               y45_tan_beta_p_printed, ERROR, -1,
               "tan β′ = (−sin2α sinβ cosβ + sinβ cosβ)/(−cosβ cos2α) = −tan ns",
               y45_tan_beta_p_corrected, "same lost cosβ as z(α); " + _SIGN_NS),
    ClosedForm("y45.tan_alpha_p", "y45", "2.2.1", "tan_ew", "tan α′ = (cos²β sin2α + sin²β)/(−cosβ cos2α)",
               y45_tan_alpha_p, AGREES_UP_TO_SIGN, -1, note=_SIGN_EW),
    ClosedForm("y45.tan_delta", "y45", "2.2.1", "tan_rotation", "tan δ = −tan β", y45_tan_delta,
               AGREES_UP_TO_SIGN, -1, note=_SIGN_D + "; |δ| = |β| at every α, as the paper says"),
    ClosedForm("x45.cq", "x45", "2.2.2", "cq", "C_Q = [[1,0,0],[0,cosβ,−sinβ],[0,sinβ,cosβ]]", x45_cq_printed, AGREES),
    ClosedForm("x45.trace_x", "x45", "2.2.2", "trace_x", "x(α) = tan2α / cosβ", x45_trace_x, AGREES),
    ClosedForm("x45.trace_z", "x45", "2.2.2", "trace_z", "z(α) = −tan β", x45_trace_z, AGREES,
               note="the E/W trace is a straight line, as the paper says"),
    ClosedForm("x45.tan_beta_p", "x45", "2.2.2", "tan_ns", "tan β′ = tan β", x45_tan_beta_p, AGREES_UP_TO_SIGN, -1,
               note=_SIGN_NS),
    ClosedForm("x45.tan_alpha_p", "x45", "2.2.2", "tan_ew", "tan α′ = sin2α/(−cos2α cosβ)", x45_tan_alpha_p,
               AGREES_UP_TO_SIGN, -1, note=_SIGN_EW),
    ClosedForm("x45.tan_delta", "x45", "2.2.2", "tan_rotation", "tan δ = −(sinβ sin2α + sinβ)/cos2α", x45_tan_delta,
               AGREES, note="same sign as the model here, unlike §2.1 and §2.2.1: the paper's δ sign is not consistent"),
    ClosedForm("x45.tan_delta.alpha0", "x45", "2.2.2", "tan_rotation", "α = 0: tan δ = −sin β", x45_tan_delta_alpha0,
               AGREES, alpha_zero=True),
)

# Errors of definition and labelling that no function can carry.
TEXT_ERRATA: tuple[str, ...] = (
    "§1.2 eq. 5 is labelled C_x; it is C_z, the rotation about the mirror-fixed z axis by α.",
    "§1.2 defines the object-plane vector as A_y = (1, 0, 0), the same as the optical axis; it is (0, 1, 0).",
    "§1.2 writes tan δ = A'_yx / A'_yz: that is cot δ. The angle from (−1, 0, 0) to A'_y in the XOZ "
    "plane is atan2(A'_yz, −A'_yx) (the model's rotation); §2 itself divides A'_yz by A'_yx.",
    "§1.2 puts the trace on the 'Y = 0 plane', which contains the mirror; §2.1 and the traces use Y = −1.",
    "§2.1 tan δ writes A'_yz / A'_xz in its label; the quantity is A'_yz / A'_yx.",
)


def closed_form(key: str) -> ClosedForm:
    """The :class:`ClosedForm` named ``key`` (KeyError if none)."""
    for cf in CLOSED_FORMS:
        if cf.key == key:
            return cf
    raise KeyError(key)


# ---------------------------------------------------------------------------------------------
# The corrected closed forms as a forward model (the model's conventions)
# ---------------------------------------------------------------------------------------------

def closed_form_vectors(mode: str, beta, alpha):
    """Corrected closed forms: line of sight ``s = P e_x`` and the (x, z) of ``v = P e_y``.

    Returns (s_x, s_y, s_z, v_x, v_z), arrays of the broadcast shape of beta, alpha (rad)."""
    sb, cb, sa, ca, s2a, c2a = _sc(beta, alpha)
    if mode == "planar":
        s2b = 2 * sb * cb
        sx = s2a * cb + ca**2 * sb**2
        sy = sb**2 * ca**2 - c2a
        sz = SQ2 * (s2b * ca**2 - s2a * sb)
        vz = SQ2 * (s2b * ca**2 + s2a * sb)
    elif mode == "y45":
        sx = sb**2 + cb**2 * s2a
        sy = -cb * c2a
        sz = sb * cb * (1 - s2a)
        vz = sb * c2a
    elif mode == "x45":
        sx = s2a + 0 * sb
        sy = -cb * c2a
        sz = -sb * c2a
        vz = -sb * cb * (1 + s2a)
    else:
        raise ValueError(f"unknown mirror mode {mode!r} (one of {', '.join(MODES)})")
    return sx, sy, sz, sy, vz  # P is symmetric: v_x = (P e_y)_x = (P e_x)_y = s_y


def closed_form_forward(mode: str, beta, alpha):
    """Corrected closed forms as a forward model: (ew, ns, rotation) in rad, docs/architecture.md §3."""
    sx, sy, sz, vx, vz = closed_form_vectors(mode, beta, alpha)
    return np.arctan2(sx, -sy), np.arctan2(sz, -sy), np.arctan2(vz, -vx)


def solve_pose(f: Callable, target: tuple[float, float], start: tuple[float, float]) -> tuple[float, float]:
    """Newton solve ``f(beta, alpha) == target`` for a scalar pose (rad); f returns a 2-tuple.

    Used to reproduce what the paper computed from its own (partly wrong) formulas."""
    x = np.array(start, dtype=float)
    t = np.asarray(target, dtype=float)
    h = 1e-7
    for _ in range(60):
        r = np.asarray(f(x[0], x[1]), dtype=float) - t
        jac = np.empty((2, 2))
        for j in range(2):
            d = np.zeros(2)
            d[j] = h
            jac[:, j] = (np.asarray(f(*(x + d)), float) - np.asarray(f(*(x - d)), float)) / (2 * h)
        step = np.linalg.solve(jac, r)
        x = x - step
        if np.max(np.abs(step)) < 1e-15:
            break
    return float(x[0]), float(x[1])


def closed_form_inverse(mode: str, ew: float, ns: float) -> tuple[float, float]:
    """Scalar inverse of :func:`closed_form_forward` near the double-angle guess: (beta, alpha), rad."""
    def f(b, a):
        e, n, _ = closed_form_forward(mode, b, a)
        return float(e), float(n)

    guess = {"planar": (ns / math.sqrt(2.0), ew / 2), "y45": (ns, ew / 2), "x45": (-ns, ew / 2)}[mode]
    return solve_pose(f, (ew, ns), guess)


def closed_forms_report() -> str:
    """One line per closed form of §2 with its verdict (and correction), then the text errata."""
    w = ["The paper's §2 closed forms against the matrix model (eqs. 1-5), docs/architecture.md §3 conventions"]
    for cf in CLOSED_FORMS:
        line = f"  [{cf.verdict}] {cf.key} (§{cf.section}): {cf.printed_text}"
        if cf.corrected_text:
            line += f"  ->  corrected: {cf.corrected_text}"
        if cf.note:
            line += f"  ({cf.note})"
        w.extend(textwrap.wrap(line, width=WIDTH, subsequent_indent="      "))
    w.append("Errata in the text")
    for e in TEXT_ERRATA:
        w.extend(textwrap.wrap("  " + e, width=WIDTH, subsequent_indent="    "))
    return "\n".join(w) + "\n"
