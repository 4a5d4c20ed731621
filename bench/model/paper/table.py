"""Table 1 of the seed paper (max mechanical angles and image rotation over the field) as
printed, as reconstructed (which target and pose reproduce each printed number, found by a
systematic search over field assignments, points and the paper's own formulas) and as
recomputed with :func:`bench.model.fov_range` over the whole field; ``table_report()`` is what
``bench model table`` prints."""
from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass

import numpy as np

from bench.model.paper.forms import (MODES, WIDTH, closed_form_forward, closed_form_inverse,
                                     planar_tan_alpha_p_printed, planar_tan_beta_p_printed,
                                     planar_tan_delta_printed, solve_pose, x45_tan_alpha_p,
                                     x45_tan_beta_p, x45_tan_delta, y45_tan_alpha_p,
                                     y45_tan_beta_p_printed, y45_tan_delta)

__all__ = ["FIELD_NS_DEG", "FIELD_EW_DEG", "COLUMNS", "TABLE1_PRINTED", "printed_decimals",
           "matches_printed", "Reconstruction", "reconstruct_table1", "Candidate",
           "SEARCH_FIELDS", "search_table1", "recompute_table1", "table_report"]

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
    smallest_b = min(MODES, key=b.__getitem__)
    smallest_a = min(MODES, key=a.__getitem__)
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
        width=WIDTH, subsequent_indent="  "))
    for r in recon:
        mark = "=" if r.reproduced else "≠"
        head = f"  {r.mode:<6} {_COL_LABEL[r.column]} {r.printed:>7} {mark} {r.value:8.4f}  "
        w.extend(textwrap.wrap(r.how, width=WIDTH, initial_indent=head, subsequent_indent=" " * len(head)))
        w.extend(textwrap.wrap(_search_summary(cands, r.mode, r.column), width=WIDTH,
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
        w.extend(textwrap.wrap(line, width=WIDTH, subsequent_indent="      "))
    w.append("")
    w.append("The paper's conclusions, checked")
    for line in _conclusions(rec):
        w.extend(textwrap.wrap(line, width=WIDTH, subsequent_indent="    "))
    return "\n".join(w) + "\n"
