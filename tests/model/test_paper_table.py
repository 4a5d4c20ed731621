"""Table 1 of the paper: reconstruction to the printed precision, recomputation = fov_range,
and the report `bench model table` prints."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bench.model import paper
from bench.cli import main
from bench.model import Mirror, fov_range

D = math.radians


@pytest.fixture(scope="module")
def recon():
    return {(r.mode, r.column): r for r in paper.reconstruct_table1()}


@pytest.fixture(scope="module")
def recomputed():
    return paper.recompute_table1()


@pytest.fixture(scope="module")
def report():
    """``paper.table_report()`` (a pure function of the model), computed once for the
    module: its text is checked, and `bench model table` must print exactly it."""
    return paper.table_report()


def test_printed_table_is_the_papers():
    assert paper.TABLE1_PRINTED == {"planar": ("7.376", "5.67", "11.499"), "y45": ("12.586", "4.489", "12.586"),
                                    "x45": ("10.5", "5.565", "12.49")}
    assert paper.matches_printed(5.6704, "5.67") and not paper.matches_printed(5.676, "5.67")
    assert paper.matches_printed(-12.4938, "12.49")


def test_every_entry_reconstructed_to_printed_precision_but_one(recon):
    assert len(recon) == 9
    for key, r in recon.items():
        ok = paper.matches_printed(r.value, r.printed)
        assert ok == r.reproduced, key
    assert [k for k, r in recon.items() if not r.reproduced] == [("x45", "alpha")]


def test_planar_entries_are_the_swapped_corner(recon):
    # independent of bench.model.paper: the model's own inverse of (ew, ns) = (-10.5°, +11.5°)
    b, a = Mirror.planar().inverse(D(-10.5), D(11.5))
    assert round(math.degrees(b), 3) == 7.376 and round(math.degrees(a), 2) == -5.67
    assert recon[("planar", "beta")].pose_deg == pytest.approx((math.degrees(b), math.degrees(a)), abs=1e-9)
    # δ = 11.499 is the rotation at the printed pose with α's sign flipped, = ns at the printed pose
    f = Mirror.planar().forward(D(7.376), D(5.67))
    g = Mirror.planar().forward(D(7.376), D(-5.67))
    assert round(math.degrees(f.rotation), 3) == 11.499
    assert round(math.degrees(g.ns), 3) == 11.499
    assert round(math.degrees(g.rotation), 3) == 9.448  # δ at the pose the paper printed
    assert math.degrees(f.ew) > 11.5  # the flipped pose is outside the 23° E/W field
    assert recon[("planar", "delta")].target_deg[0] == pytest.approx(math.degrees(f.ew), abs=1e-9)


def test_y45_entries_come_from_the_papers_wrong_ns_formula(recon):
    r = recon[("y45", "beta")]
    b, a = (D(x) for x in r.pose_deg)
    # the paper's printed formulas put that pose on the corner (11.5°, 10.5°) ...
    assert math.degrees(math.atan(-paper.y45_tan_alpha_p(b, a))) == pytest.approx(11.5, abs=1e-9)
    assert math.degrees(math.atan(-paper.y45_tan_beta_p_printed(b, a))) == pytest.approx(10.5, abs=1e-9)
    # ... the matrix model does not: it looks 0.047° beyond the N/S edge
    f = Mirror.y45().forward(b, a)
    assert math.degrees(f.ew) == pytest.approx(11.5, abs=1e-9)
    assert math.degrees(f.ns) == pytest.approx(10.546951, abs=1e-6)
    assert math.degrees(f.rotation) == pytest.approx(r.pose_deg[0], abs=1e-12)  # δ = β
    assert round(r.pose_deg[0], 3) == 12.586 and round(r.pose_deg[1], 3) == 4.489


def test_x45_alpha_is_not_any_candidate_and_delta_is_from_the_printed_alpha(recon):
    f = Mirror.x45().forward(D(10.5), D(5.565))
    assert round(abs(math.degrees(f.rotation)), 2) == 12.49
    assert math.degrees(f.ew) == pytest.approx(11.3147, abs=1e-4)
    b, a = Mirror.x45().inverse(D(11.5), D(10.5))
    assert round(math.degrees(a), 3) == 5.656 and math.degrees(b) == pytest.approx(-10.5, abs=1e-12)
    # the search the report claims: no half-field, candidate β and tan α′ form of the paper gives 5.565°
    forms = [paper.planar_tan_alpha_p_printed, paper.planar_tan_alpha_p_corrected, paper.y45_tan_alpha_p,
             paper.x45_tan_alpha_p]
    alphas = np.radians(np.linspace(0.0, 8.0, 80001))
    for form in forms:
        for beta in (0.0, 7.376, 9.5, 10.4, 10.5, 11.5, 12.586, -10.5, -11.5):
            ew = np.degrees(np.arctan(np.abs(form(D(beta), alphas))))
            for half in (9.5, 10.4, 10.5, 11.5):
                hits = np.nonzero(np.diff(np.sign(ew - half)))[0]
                for i in hits:
                    assert round(math.degrees(alphas[i]), 3) != 5.565, (form.__name__, beta, half)


def test_recomputed_is_fov_range(recomputed):
    for mode in paper.MODES:
        r = fov_range(Mirror.named(mode), D(23.0), D(21.0))
        got = recomputed[mode]
        assert got["beta"][0] == pytest.approx(math.degrees(r.beta_max), abs=1e-12)
        assert got["alpha"][0] == pytest.approx(math.degrees(r.alpha_max), abs=1e-12)
        assert got["delta"][0] == pytest.approx(math.degrees(r.rotation_max), abs=1e-12)
        assert got["alpha"][1] == pytest.approx(tuple(math.degrees(x) for x in r.alpha_at), abs=1e-12)


def test_recomputed_against_a_dense_grid_of_the_field(recomputed):
    ew, ns = np.meshgrid(np.radians(np.linspace(-11.5, 11.5, 231)), np.radians(np.linspace(-10.5, 10.5, 211)))
    want = {"planar": (8.1346286, 6.0885846, 12.5331371), "y45": (12.5331371, 6.4383705, 12.5331371),
            "x45": (10.5, 5.75, 12.5331371)}
    for mode in paper.MODES:
        m = Mirror.named(mode)
        b, a = m.inverse(ew, ns)
        rot = m.forward(b, a).rotation
        grid = [np.degrees(np.max(np.abs(x))) for x in (b, a, rot)]
        got = [recomputed[mode][c][0] for c in paper.COLUMNS]
        for g, v, w in zip(grid, got, want[mode]):
            assert v >= g - 1e-9  # fov_range searches at least as well as a 0.1° grid
            assert v == pytest.approx(g, abs=1e-6)  # the maxima sit on grid nodes (corners, edge midpoints)
            assert v == pytest.approx(w, abs=1e-6)
    # x45's largest |α| is at an E/W edge midpoint, not a corner
    # (the maximum is flat in ns, quadratic: its place is found to ~1e-5°, its value to 1e-12)
    assert abs(recomputed["x45"]["alpha"][1][1]) < 1e-3 and abs(recomputed["x45"]["alpha"][1][0]) == pytest.approx(11.5)


def test_report_text(recomputed, report):
    text = report
    for head in ("(1) As printed", "(2) As reconstructed", "(3) Recomputed with fov_range",
                 "Differences (printed -> recomputed)", "The paper's conclusions, checked"):
        assert head in text
    assert "  planar     7.376     5.67   11.499" in text
    assert "x45    α   5.565 ≠   5.6562  NOT reproduced" in text
    assert text.count(" = ") >= 8
    diffs = text.split("Differences")[1].split("The paper's conclusions")[0]
    # every printed entry but x45 β differs from the recomputation: 8 difference lines
    assert sum(1 for ln in diffs.splitlines() if ln.startswith("  ") and ": printed " in ln) == 8
    assert "x45    β: printed" not in diffs
    assert "even in that field the largest |β| is 8.832°" in diffs.replace("\n      ", " ")
    # planar α: the swapped field's largest |α| is the printed 5.670° itself, at the corner used
    sw = fov_range(Mirror.planar(), D(21.0), D(23.0))
    assert round(math.degrees(sw.alpha_max), 3) == 5.670 and round(math.degrees(sw.alpha_at[0]), 6) == -10.5
    assert ("in that field 5.670° at (ew, ns) = (-10.50°, +11.50°) is the largest |α|"
            in diffs.replace("\n      ", " "))
    flat = " ".join(text.split())
    # x45 δ: the printed pose (10.5°, 5.565°) looks at ew = 11.3147°, 0.185° inside the 11.5° edge
    assert "which falls 0.185° short of the E/W field edge" in flat
    assert "α NO (x45 5.750°, planar 6.089°, y45 6.438°)" in flat
    assert "'and the smallest image rotation': NO." in flat


def test_cli_prints_the_report(capsys, report):
    assert main(["model", "table"]) == 0
    assert capsys.readouterr().out == report


def test_systematic_search_pins_down_each_reconstruction():
    cands = paper.search_table1()
    by = {}
    for c in cands:
        by.setdefault((c.mode, c.column), []).append(c)
    for col in ("beta", "alpha"):
        got = {(c.source, c.field, c.point, c.target_deg) for c in by[("planar", col)]}
        assert got == {("matrix model", "swapped 21° E/W x 23° N/S", "corner", (-10.5, s * 11.5)) for s in (1, -1)}
        got = {(c.source, c.field, c.target_deg) for c in by[("y45", col)]}
        assert got == {("paper's printed formulas", "stated 23° E/W x 21° N/S", (11.5, s * 10.5)) for s in (1, -1)}
    # planar δ needs the pose rounded as printed (the exact pose gives 11.500)
    assert {c.quantity for c in by[("planar", "delta")]} == {"|δ| at pose rounded, α flipped", "|ns| at pose rounded"}
    assert ("x45", "alpha") not in by and ("x45", "delta") not in by
    assert len(by[("x45", "beta")]) == 12  # |β| = 10.5 at every N/S-edge point, both sources
    for c in cands:
        assert paper.matches_printed(c.value, paper.TABLE1_PRINTED[c.mode][paper.COLUMNS.index(c.column)])
