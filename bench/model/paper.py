"""The seed paper's closed forms (its §2) and its Table 1, checked against the matrix model.

The paper (``seed/scan-mirror-imaging-paper.md``) derives, for each of its three mirror modes,
closed forms for the optical-axis trace, the optical scan angles and the image rotation from
its matrix form (eqs. 1-5). The matrix form is authoritative (docs/architecture.md §3); the closed forms
carry typesetting/OCR errors. This module holds:

- every closed form of §2 *as printed* (vectorised, radians in, plain values out),
- the verdict on each (agrees / agrees up to the paper's sign / error) with the corrected
  expression where it is wrong (``CLOSED_FORMS``; ``tests/model/test_paper.py`` proves each),
- Table 1 as printed, as reconstructed (which target and pose reproduce each printed number)
  and as recomputed with :func:`bench.model.fov_range` over the whole field
  (``table_report()`` is what ``bench model table`` prints).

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

SQ2 = math.sqrt(2.0) / 2.0  # the paper's "√2/2"

# verdicts
AGREES = "agrees"
AGREES_UP_TO_SIGN = "agrees up to sign"
ERROR = "error"

MODES = ("planar", "y45", "x45")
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


# ---------------------------------------------------------------------------------------------
# Table 1: as printed, reconstructed, recomputed
# ---------------------------------------------------------------------------------------------

FIELD_NS_DEG = 21.0  # full optical field, N/S (paper §1.1)
FIELD_EW_DEG = 23.0  # full optical field, E/W
COLUMNS = ("beta", "alpha", "delta")
# Table 1 as printed (strings keep the printed precision): max |β| (N/S), max |α| (E/W), max |δ|
TABLE1_PRINTED: dict[str, tuple[str, str, str]] = {
    "planar": ("7.376", "5.67", "11.499"),
    "y45": ("12.586", "4.489", "12.586"),
    "x45": ("10.5", "5.565", "12.49"),
}
_COL_LABEL = {"beta": "β", "alpha": "α", "delta": "δ"}
_WIDTH = 110  # report line width


def printed_decimals(text: str) -> int:
    """Number of decimals a printed table entry carries ("5.67" -> 2)."""
    return len(text.split(".")[1]) if "." in text else 0


def matches_printed(value: float, text: str) -> bool:
    """True when ``value`` (degrees) rounds to the printed entry ``text`` at its precision."""
    return round(abs(value), printed_decimals(text)) == round(float(text), printed_decimals(text))


@dataclass(frozen=True)
class Reconstruction:
    """What reproduces one printed entry of Table 1: ``value`` (deg) and how it was found.

    ``reproduced`` is False when no candidate reproduces the printed number."""

    mode: str
    column: str
    printed: str
    value: float
    reproduced: bool
    how: str
    pose_deg: tuple[float, float]   # (β, α) behind the number
    target_deg: tuple[float, float]  # (ew, ns) that pose actually looks at (matrix model)


def _deg(x) -> float:
    return math.degrees(float(x))


def _rad(x) -> float:
    return math.radians(float(x))


def _looks_at(mode: str, beta: float, alpha: float) -> tuple[float, float, float]:
    ew, ns, rot = closed_form_forward(mode, beta, alpha)
    return _deg(ew), _deg(ns), _deg(rot)


def reconstruct_table1() -> list[Reconstruction]:
    """Reproduce each printed entry of Table 1 from the target and pose the paper must have used.

    Found by a search over half-fields 10.5°/11.5° in either assignment, corners and edge
    midpoints, with the matrix model and with the paper's own closed forms."""
    out: list[Reconstruction] = []
    hn, he = FIELD_NS_DEG / 2, FIELD_EW_DEG / 2  # 10.5, 11.5

    def add(mode, col, value, how, pose, reproduced=None):
        text = TABLE1_PRINTED[mode][COLUMNS.index(col)]
        ok = matches_printed(value, text) if reproduced is None else reproduced
        ew, ns, _ = _looks_at(mode, _rad(pose[0]), _rad(pose[1]))
        out.append(Reconstruction(mode, col, text, abs(value), ok, how, pose, (ew, ns)))

    # planar: the exact inverse of the corner (ew, ns) = (-10.5°, +11.5°): the 21°/23° swapped
    b, a = closed_form_inverse("planar", _rad(-hn), _rad(he))
    pb, pa = _deg(b), _deg(a)
    add("planar", "beta", pb, f"|β| of the exact inverse of (ew, ns) = (−{hn}°, +{he}°): the 21°/23° axes "
        "swapped (21° taken as E/W), one corner only", (pb, pa))
    add("planar", "alpha", pa, "|α| of the same inverse (5.670 printed as 5.67)", (pb, pa))
    # δ: from the pose as printed (rounded), with α's sign flipped
    qb, qa = float(TABLE1_PRINTED["planar"][0]), float(TABLE1_PRINTED["planar"][1])
    ew_f, ns_f, rot_flipped = _looks_at("planar", _rad(qb), _rad(qa))
    _, _, rot_pose = _looks_at("planar", _rad(qb), _rad(-qa))
    add("planar", "delta", rot_flipped,
        f"δ at the printed pose with α's sign flipped, (β, α) = ({qb}°, +{qa}°) [the corner itself needs "
        f"α = −{qa}°]; that pose looks at (ew, ns) = ({ew_f:.3f}°, {ns_f:.3f}°), outside the field. The same "
        f"number is ns at the printed pose itself (planar: δ(β, α) = ns(β, −α)); δ there is {abs(rot_pose):.3f}°",
        (qb, qa))

    # y45: the paper's own tan α′ and tan β′ (with the lost cos β) solved for the corner (+11.5°, +10.5°)
    def paper_y45(bb, aa):  # paper's signs: α′ = −ew, β′ = −ns
        return (-math.atan(float(y45_tan_alpha_p(bb, aa))), -math.atan(float(y45_tan_beta_p_printed(bb, aa))))

    b, a = solve_pose(paper_y45, (_rad(he), _rad(hn)), (_rad(hn), _rad(he / 2)))
    pb, pa = _deg(b), _deg(a)
    ew_y, ns_y, rot_y = _looks_at("y45", b, a)
    add("y45", "beta", pb, f"the paper's own tan α′ and tan β′ (the latter missing a cos β) solved for "
        f"(ew, ns) = (+{he}°, +{hn}°); in the matrix model that pose looks at ns = {ns_y:.3f}°, not {hn}°", (pb, pa))
    add("y45", "alpha", pa, "|α| of the same solve", (pb, pa))
    add("y45", "delta", rot_y, f"δ = β at that pose (tan δ = −tan β holds exactly); {abs(rot_y):.3f}°", (pb, pa))

    # x45: β = ns exactly; α not reproduced; δ from the printed pose
    b, a = closed_form_inverse("x45", _rad(he), _rad(hn))
    add("x45", "beta", _deg(b), f"|ns| = |β| exactly for x45: the N/S half-field {hn}°", (_deg(b), _deg(a)))
    pb, pa = hn, float(TABLE1_PRINTED["x45"][1])
    ew_x, ns_x, rot_x = _looks_at("x45", _rad(pb), _rad(pa))
    add("x45", "alpha", _deg(a),
        f"NOT reproduced: the corner (±{he}°, ±{hn}°) needs |α| = {abs(_deg(a)):.3f}° (possibly a slip in the digits); "
        f"the printed pose ({pb}°, {pa}°) looks at ew = {ew_x:.3f}°. No half-field (9.5, 10.4, 10.5, "
        f"11.5) with any candidate β and any of the paper's tan α′ forms gives {pa}°; closest: "
        f"tan 2α = tan {he}° cos²{hn}° → "
        f"{_deg(math.atan(math.tan(_rad(he)) * math.cos(_rad(hn)) ** 2)) / 2:.3f}°",
        (_deg(b), _deg(a)), reproduced=False)
    add("x45", "delta", rot_x, f"|δ| at the printed pose (β, α) = ({pb}°, {pa}°): consistent with the "
        f"printed α, not with the corner", (pb, pa))
    return out


@dataclass(frozen=True)
class Candidate:
    """One number the systematic search produced that rounds to a printed Table 1 entry."""

    mode: str
    column: str
    value: float  # degrees, magnitude
    quantity: str  # e.g. "|β|", "|δ| at pose rounded, α flipped"
    source: str  # "matrix model" or "paper's printed formulas"
    field: str  # which field assignment
    point: str  # "corner", "E/W edge midpoint", "N/S edge midpoint"
    target_deg: tuple[float, float]


# the paper's tan α′, tan β′ and tan δ as printed, per mode (its signs: α′ = −ew, β′ = −ns)
_PRINTED_SCAN = {
    "planar": (planar_tan_alpha_p_printed, planar_tan_beta_p_printed, planar_tan_delta_printed),
    "y45": (y45_tan_alpha_p, y45_tan_beta_p_printed, y45_tan_delta),
    "x45": (x45_tan_alpha_p, x45_tan_beta_p, x45_tan_delta),
}
SEARCH_FIELDS = {  # name -> (E/W half-field, N/S half-field), degrees
    "stated 23° E/W x 21° N/S": (11.5, 10.5),
    "swapped 21° E/W x 23° N/S": (10.5, 11.5),
    "effective 20.8° E/W x 19° N/S": (10.4, 9.5),
    "effective, swapped": (9.5, 10.4),
}


def _search_poses(mode: str, ew: float, ns: float) -> dict:
    """Poses (rad) for target (ew, ns) (deg): the matrix model's, and the paper's formulas' if they solve."""
    poses = {"matrix model": closed_form_inverse(mode, _rad(ew), _rad(ns))}
    fa, fb, _ = _PRINTED_SCAN[mode]

    def f(b, a):
        with np.errstate(all="ignore"):
            return -math.atan(float(fa(b, a))), -math.atan(float(fb(b, a)))

    try:
        b, a = solve_pose(f, (_rad(ew), _rad(ns)), poses["matrix model"])
    except np.linalg.LinAlgError:  # the printed planar tan β′ is singular at β = 0
        return poses
    if abs(b) < 1.0 and abs(a) < 1.0 and np.allclose(f(b, a), (_rad(ew), _rad(ns)), atol=1e-12):
        poses["paper's printed formulas"] = (b, a)
    return poses


def search_table1() -> list[Candidate]:
    """Systematic search for what reproduces each printed Table 1 entry.

    Field assignments ``SEARCH_FIELDS`` x corners and edge midpoints x poses from the matrix model
    and from the paper's printed tan α′/tan β′; quantities |β|, |α| and, for δ: |δ|, |ns| and the
    paper's printed δ at the pose, with α's sign flipped, and at the pose rounded as printed
    (3 decimals). Returns every candidate that rounds to the printed entry."""
    out = []
    for mode in MODES:
        texts = dict(zip(COLUMNS, TABLE1_PRINTED[mode]))
        for fname, (he, hn) in SEARCH_FIELDS.items():
            points = [(se * he, sn * hn, "corner") for se in (1, -1) for sn in (1, -1)]
            points += [(se * he, 0.0, "E/W edge midpoint") for se in (1, -1)]
            points += [(0.0, sn * hn, "N/S edge midpoint") for sn in (1, -1)]
            for ew, ns, kind in points:
                for src, (b, a) in _search_poses(mode, ew, ns).items():
                    cands = [("beta", "|β|", _deg(b)), ("alpha", "|α|", _deg(a)), ("delta", "|β|", _deg(b))]
                    rb, ra = _rad(round(_deg(b), 3)), _rad(round(_deg(a), 3))
                    variants = {"pose": (b, a), "pose, α flipped": (b, -a), "pose rounded": (rb, ra),
                                "pose rounded, α flipped": (rb, -ra)}
                    for lab, (bb, aa) in variants.items():
                        _, n2, r2 = closed_form_forward(mode, bb, aa)
                        with np.errstate(all="ignore"):
                            pd = math.atan(float(_PRINTED_SCAN[mode][2](bb, aa)))
                        cands += [("delta", f"|δ| at {lab}", _deg(r2)), ("delta", f"|ns| at {lab}", _deg(n2)),
                                  ("delta", f"paper's printed δ at {lab}", _deg(pd))]
                    for col, qname, v in cands:
                        if math.isfinite(v) and matches_printed(v, texts[col]):
                            out.append(Candidate(mode, col, abs(v), qname, src, fname, kind, (ew, ns)))
    return out


def recompute_table1(fov_ew_deg: float = FIELD_EW_DEG, fov_ns_deg: float = FIELD_NS_DEG) -> dict:
    """Table 1 recomputed with :func:`bench.model.fov_range` over the whole field (deg).

    Returns ``{mode: {"beta"|"alpha"|"delta": (max_deg, (ew_deg, ns_deg) where)}}``."""
    from bench.model import Mirror, fov_range  # lazy: the paper module is light without it

    out = {}
    for mode in MODES:
        r = fov_range(Mirror.named(mode), _rad(fov_ew_deg), _rad(fov_ns_deg))
        out[mode] = {
            "beta": (_deg(r.beta_max), tuple(_deg(x) for x in r.beta_at)),
            "alpha": (_deg(r.alpha_max), tuple(_deg(x) for x in r.alpha_at)),
            "delta": (_deg(r.rotation_max), tuple(_deg(x) for x in r.rotation_at)),
        }
    return out


def _search_summary(cands: list[Candidate], mode: str, column: str) -> str:
    """'search: n matches: ...' for one printed entry, grouped by pose source and field."""
    mine = [c for c in cands if c.mode == mode and c.column == column]
    if not mine:
        return "search: no candidate from a field point reproduces it"
    groups: dict = {}
    for c in mine:
        groups.setdefault((c.source, c.field), set()).add((c.point, c.target_deg))
    parts = []
    for (src, fld), pts in groups.items():
        kinds: dict = {}
        for kind, tgt in sorted(pts):
            kinds.setdefault(kind, []).append(f"({tgt[0]:+g}°, {tgt[1]:+g}°)")
        where = "; ".join(f"{k} {' '.join(v)}" for k, v in kinds.items())
        parts.append(f"{src}, {fld} field: {where}")
    return f"search: {len(mine)} match{'es' if len(mine) != 1 else ''}, " + " | ".join(parts)


def _at(where) -> str:
    e, n = (0.0 if abs(x) < 5e-3 else x for x in where)  # no "-0.00"
    return f"(ew, ns) = ({e:+.2f}°, {n:+.2f}°)"


def _differences(recon: list[Reconstruction], rec: dict, swapped: dict) -> list[str]:
    """One line per printed entry that the recomputation does not confirm, saying why.

    ``swapped`` is the recomputation for the field with the axes swapped (what the paper used)."""
    lines = []
    sb, sat = swapped["planar"]["beta"]
    sa, saat = swapped["planar"]["alpha"]
    x45_ew, _, _ = _looks_at("x45", _rad(TABLE1_PRINTED["x45"][0]), _rad(TABLE1_PRINTED["x45"][1]))
    why = {
        ("planar", "beta"): "the paper took one corner of a field with the axes swapped (E/W ±10.5°, N/S ±11.5°); "
                            f"even in that field the largest |β| is {sb:.3f}° at {_at(sat)}",
        ("planar", "alpha"): f"the axes swapped: in that field {sa:.3f}° at {_at(saat)} is the largest |α|, "
                             "so the corner was the right one here; the stated 23° E/W field needs more",
        ("planar", "delta"): "evaluated at a pose outside the field (α's sign flipped), not at the worst target",
        ("y45", "beta"): "solved from the paper's own N/S formula, which lost a factor cos β",
        ("y45", "alpha"): "same solve, and only the east corner: |α| is largest at the west corners",
        ("y45", "delta"): "δ = β holds, but β itself came from the wrong formula",
        ("x45", "beta"): "",
        ("x45", "alpha"): "not reproducible; the largest |α| is at the E/W edge midpoints (β = 0, α = ew/2), "
                          "not at a corner",
        ("x45", "delta"): f"evaluated at the printed pose, which falls {FIELD_EW_DEG / 2 - x45_ew:.3f}° short of "
                          "the E/W field edge",
    }
    for r in recon:
        value, where = rec[r.mode][r.column]
        if matches_printed(value, r.printed):
            continue
        lines.append(f"  {r.mode:<6} {_COL_LABEL[r.column]}: printed {r.printed}°, recomputed {value:.3f}° at "
                     f"{_at(where)}: {why[(r.mode, r.column)]}")
    return lines


def _conclusions(rec: dict) -> list[str]:
    """The paper's conclusions set against the recomputed table, plainly."""
    b = {m: rec[m]["beta"][0] for m in MODES}
    a = {m: rec[m]["alpha"][0] for m in MODES}
    d = {m: rec[m]["delta"][0] for m in MODES}
    fmt = lambda v: ", ".join(f"{m} {v[m]:.3f}°" for m in sorted(MODES, key=v.get))  # noqa: E731
    lines = []
    smallest_b = min(MODES, key=b.get)
    smallest_a = min(MODES, key=a.get)
    lines.append(f"  'The planar mirror has the smallest swing angles': β {'yes' if smallest_b == 'planar' else 'NO'} "
                 f"({fmt(b)}); α {'yes' if smallest_a == 'planar' else 'NO'} ({fmt(a)}). The paper's own table "
                 f"already has planar's α (5.67°) the largest of the three.")
    spread = max(d.values()) - min(d.values())
    lines.append(f"  'and the smallest image rotation': NO. The largest |δ| is the same in all three modes "
                 f"({fmt(d)}; spread {spread:.1e}°): one flat mirror sending the fixed input axis e_x into a "
                 f"line of sight s has its normal along e_x − s, so P and δ depend on the target only, "
                 f"not on how the gimbal is built. Table 1's differing δ come from evaluating different poses.")
    lines.append("  'Mechanical and optical angles are not simply 1:2': confirmed. At α = 0: tan ns = √2 tan β "
                 "(planar), tan ns = sin β (y45), ns = −β (x45); only E/W at β = 0 is exactly ew = 2α.")
    lines.append("  'y45: δ = β at every E/W position' and 'x45: the E/W trace is a straight line': confirmed "
                 "exactly by the matrix model.")
    return lines


def table_report() -> str:
    """The text ``bench model table`` prints: Table 1 as printed, reconstructed and recomputed."""
    recon = reconstruct_table1()
    cands = search_table1()
    rec = recompute_table1()
    swapped = recompute_table1(fov_ew_deg=FIELD_NS_DEG, fov_ns_deg=FIELD_EW_DEG)
    w = []
    w.append(f"Table 1 of the paper (max mechanical angles and image rotation, degrees) for the "
             f"{FIELD_NS_DEG:g}° (N/S) x {FIELD_EW_DEG:g}° (E/W) optical field, three ways.")
    w.append("Conventions: docs/architecture.md §3 (ew > 0 east, ns > 0 north, δ = rotation); magnitudes compared.")
    w.append("")
    w.append("(1) As printed")
    w.append(f"  {'mode':<7}{'β (N/S)':>9}{'α (E/W)':>9}{'δ':>9}")
    for m in MODES:
        w.append(f"  {m:<7}" + "".join(f"{v:>9}" for v in TABLE1_PRINTED[m]))
    w.append("")
    w.append("(2) As reconstructed: the target and pose behind each printed number")
    w.extend(textwrap.wrap(
        "  Searched: 4 field assignments (stated, swapped, the effective 20.8° x 19° and its swap) x corners and "
        "edge midpoints x poses from the matrix model and from the paper's printed tan α′, tan β′; for δ also "
        "|ns| and the paper's printed δ, at the pose, with α's sign flipped, and at the pose rounded as printed.",
        width=_WIDTH, subsequent_indent="  "))
    for r in recon:
        mark = "=" if r.reproduced else "≠"
        head = f"  {r.mode:<6} {_COL_LABEL[r.column]} {r.printed:>7} {mark} {r.value:8.4f}  "
        w.extend(textwrap.wrap(r.how, width=_WIDTH, initial_indent=head, subsequent_indent=" " * len(head)))
        w.extend(textwrap.wrap(_search_summary(cands, r.mode, r.column), width=_WIDTH,
                               initial_indent=" " * len(head), subsequent_indent=" " * (len(head) + 2)))
    w.append("")
    w.append("(3) Recomputed with fov_range over the whole field (boundary and interior)")
    w.append(f"  {'mode':<7}{'|β|max':>8}  {'where':<30}{'|α|max':>8}  {'where':<30}{'|δ|max':>8}  where")
    for m in MODES:
        row = f"  {m:<7}"
        for col in COLUMNS:
            v, at = rec[m][col]
            row += f"{v:8.3f}  {_at(at):<30}"
        w.append(row.rstrip())
    w.append("  (x45: |β| = |ns| along the whole N/S edge; fov_range names one point of it. The field is "
             "symmetric in ns: each maximum recurs at ns → −ns.)")
    w.append("")
    w.append("Differences (printed -> recomputed), one line each")
    for line in _differences(recon, rec, swapped) or ["  none"]:
        w.extend(textwrap.wrap(line, width=_WIDTH, subsequent_indent="      "))
    w.append("")
    w.append("The paper's conclusions, checked")
    for line in _conclusions(rec):
        w.extend(textwrap.wrap(line, width=_WIDTH, subsequent_indent="    "))
    return "\n".join(w) + "\n"


def closed_forms_report() -> str:
    """One line per closed form of §2 with its verdict (and correction), then the text errata."""
    w = ["The paper's §2 closed forms against the matrix model (eqs. 1-5), docs/architecture.md §3 conventions"]
    for cf in CLOSED_FORMS:
        line = f"  [{cf.verdict}] {cf.key} (§{cf.section}): {cf.printed_text}"
        if cf.corrected_text:
            line += f"  ->  corrected: {cf.corrected_text}"
        if cf.note:
            line += f"  ({cf.note})"
        w.extend(textwrap.wrap(line, width=_WIDTH, subsequent_indent="      "))
    w.append("Errata in the text")
    for e in TEXT_ERRATA:
        w.extend(textwrap.wrap("  " + e, width=_WIDTH, subsequent_indent="    "))
    return "\n".join(w) + "\n"


def main() -> int:
    """Print the closed-form verdicts, then Table 1 (``python -m bench.paper``)."""
    import sys

    sys.stdout.write(closed_forms_report() + "\n" + table_report())
    return 0


if __name__ == "__main__":  # python -m bench.model.paper
    raise SystemExit(main())
