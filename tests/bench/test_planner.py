"""The planner: coverage checked independently (exact back-projection of sample points
through the model's mirror normal), frames left out, order, branch continuity, timing, limits."""
from __future__ import annotations

import copy
import re
import math
from pathlib import Path

import numpy as np
import pytest
import shapely

from bench.scene import coverage as cov
from bench.scene import grid
from bench.scene import planner
from bench.scene.config import GEO_RADIUS_KM, EARTH_A_KM, load_rig, load_scene, rig_from_dict, DEFAULT_RIG
from bench.errors import InputError
from bench.scene.grid import plan_grid
from bench.scene.motion import move_time
from bench.scene import sweep as sw
from bench.scene.planner import make_plan, region_geometry

ROOT = Path(__file__).resolve().parents[2]
D = np.radians


@pytest.fixture(scope="module")
def rig():
    return load_rig(None)


@pytest.fixture(scope="module")
def disk_plan(rig):
    return make_plan(load_scene(ROOT / "scenes" / "full_disk.toml"), rig)


@pytest.fixture(scope="module")
def sector_plan(rig):
    return make_plan(load_scene(ROOT / "scenes" / "sector.toml"), rig)


def scene_file(tmp_path, region: str, *, mirror="planar", frame=2.0, overlap=0.1, extra=""):
    p = tmp_path / "s.toml"
    p.write_text(f'[mirror]\nmode = "{mirror}"\n[region]\n{region}\n[frame]\new_deg = {frame}\n'
                 f'ns_deg = {frame}\noverlap = {overlap}\n{extra}')
    return load_scene(p)


def inside_frames(mirror, beta, alpha, frame_ew, frame_ns, ew, ns, margin=1e-12):
    """(P, F) bool: sample point p lies inside frame f's true footprint. Exact: the sample's
    line of sight reflected back through the mirror at the frame's pose (P is its own inverse)
    must land inside the detector rectangle (object-side offsets atan(-d_y/d_x), atan(d_z/d_x))."""
    s = cov.los_from_angles(ew, ns)                                   # (P, 3)
    n = mirror.normal(np.asarray(beta), np.asarray(alpha))           # (F, 3), the model's own
    d = s[:, None, :] - 2.0 * np.einsum("pj,fj->pf", s, n)[..., None] * n[None, :, :]
    e = np.arctan2(-d[..., 1], d[..., 0])
    m = np.arctan2(d[..., 2], d[..., 0])
    return (np.abs(e) <= frame_ew / 2 + margin) & (np.abs(m) <= frame_ns / 2 + margin)


def disk_samples(step_deg=0.1):
    g = np.arange(-9.0, 9.0 + 1e-9, step_deg)
    ew, ns = (a.ravel() for a in np.meshgrid(D(g), D(g)))
    on = cov.hits_earth(cov.los_from_angles(ew, ns))
    return ew[on], ns[on]


# ----------------------------------------------------------------------------- geometry

def test_earth_disk_extremes_match_the_ellipsoid_tangents():
    disk = region_geometry(load_scene(ROOT / "scenes" / "full_disk.toml"))
    ew0, ns0, ew1, ns1 = disk.bounds
    b = EARTH_A_KM * (1 - 1 / 298.257223563)
    assert math.degrees(ew1) == pytest.approx(math.degrees(math.asin(EARTH_A_KM / GEO_RADIUS_KM)), abs=1e-6)
    assert ew0 == pytest.approx(-ew1, abs=1e-12)
    assert math.degrees(ew1) == pytest.approx(8.7005, abs=1e-4)
    polar = math.atan(b / math.sqrt(GEO_RADIUS_KM ** 2 - EARTH_A_KM ** 2))
    assert ns1 == pytest.approx(polar, abs=1e-7) and ns0 == pytest.approx(-polar, abs=1e-7)


def test_geodetic_los_matches_pyproj_geos():
    pyproj = pytest.importorskip("pyproj")
    sub = 104.7
    h = (GEO_RADIUS_KM - EARTH_A_KM) * 1000.0
    tr = pyproj.Transformer.from_crs("EPSG:4326", pyproj.CRS.from_proj4(
        f"+proj=geos +lon_0={sub} +h={h} +sweep=x +ellps=WGS84 +units=m"), always_xy=True)
    lat = np.array([0.0, 20.0, 45.0, -30.0, 60.0])
    lon = np.array([104.7, 130.0, 105.0, 80.0, 150.0])
    x, y = tr.transform(lon, lat)
    los, visible = cov.geodetic_los(D(lat), D(lon), D(sub))
    assert visible.all()
    # geos with sweep=x: x = asin(east), y = atan(north / nadir)
    np.testing.assert_allclose(np.arcsin(los[:, 0]), np.asarray(x) / h, atol=1e-9)
    np.testing.assert_allclose(np.arctan2(los[:, 2], -los[:, 1]), np.asarray(y) / h, atol=1e-9)
    far, vis = cov.geodetic_los(D(0.0), D(sub + 100.0), D(sub))
    assert not vis


def test_geometry_agrees_with_the_models_earth_point():
    from bench.model.earth import earth_point

    sub = D(104.7)
    lat = D(np.array([0.0, 20.0, 45.0, -30.0, 60.0, -75.0]))
    lon = D(np.array([104.7, 130.0, 105.0, 80.0, 150.0, 110.0]))
    los, visible = cov.geodetic_los(lat, lon, sub)
    assert visible.all()
    la, lo = earth_point(los, sub)
    np.testing.assert_allclose(la, lat, atol=1e-9)
    np.testing.assert_allclose(lo, lon, atol=1e-9)
    # hit test: the same verdict as earth_point's NaN, on rays straddling the limb
    g = D(np.linspace(-9.0, 9.0, 301))
    ew, ns = (a.ravel() for a in np.meshgrid(g, g))
    rays = cov.los_from_angles(ew, ns)
    assert (cov.hits_earth(rays) == ~np.isnan(earth_point(rays, sub)[0])).all()
    # the disk outline sits on the limb: just inside hits, just outside misses
    x, y = np.asarray(cov.earth_disk().exterior.xy)
    r = np.hypot(x, y)
    inner = cov.los_from_angles(x * (1 - 1e-7), y * (1 - 1e-7))
    outer = cov.los_from_angles(x * (1 + 1e-7), y * (1 + 1e-7))
    assert cov.hits_earth(inner).all() and not cov.hits_earth(outer).any()
    assert not np.isnan(earth_point(inner, sub)[0]).any() and np.isnan(earth_point(outer, sub)[0]).all()
    assert r.min() > D(8.66) and r.max() < D(8.73)


def test_sector_across_the_antimeridian(tmp_path, rig):
    sc = scene_file(tmp_path, 'kind = "sector"\nsub_lon_deg = 175\nlat_min_deg = -10\n'
                    'lat_max_deg = 10\nlon_min_deg = 170\nlon_max_deg = -170', frame=2.0)
    assert math.degrees(sc.region.lon_max) == pytest.approx(190.0, abs=1e-12)
    p = make_plan(sc, rig)
    # 170 E .. 170 W from 175 E: -5 .. +15 deg of longitude; the E/W extremes are on the
    # equator, where the ellipsoid is a circle of radius a: ew = atan2(a sin dl, r - a cos dl)
    ew0, _, ew1, _ = p.region.bounds
    for got, dl in ((ew0, -5.0), (ew1, 15.0)):
        want = math.atan2(EARTH_A_KM * math.sin(D(dl)), GEO_RADIUS_KM - EARTH_A_KM * math.cos(D(dl)))
        assert got == pytest.approx(want, abs=1e-6)
    assert p.coverage.complete and len(p.frames) == 4


# ----------------------------------------------------------------------------- coverage

def test_full_disk_coverage_is_really_complete(disk_plan):
    sc = disk_plan.scene
    img = [f for f in disk_plan.frames if f.kind == "image"]
    ew, ns = disk_samples(0.1)
    assert len(ew) > 20000
    inside = inside_frames(sc.mirror, [f.beta for f in img], [f.alpha for f in img],
                           sc.frame_ew, sc.frame_ns, ew, ns)
    assert inside.any(axis=1).all()
    assert disk_plan.coverage.complete and disk_plan.coverage.uncovered_area == 0.0


def test_too_sparse_grid_is_detected_as_a_gap(rig):
    sc = load_scene(ROOT / "scenes" / "full_disk.toml")
    region = region_geometry(sc)
    step = sc.frame_ew * (1 - sc.overlap)  # the nominal 1.8 deg: rotated frames leave gaps
    g = plan_grid(sc, rig, region, step, step)
    assert g["uncovered"] > 100 * planner.UNCOVERED_TOL * region.area
    # the gap is real: a point inside each hole lies in no frame's true footprint (exact
    # back-projection of the model's mirror normal)
    union = shapely.union_all(g["polys"])
    holes = shapely.get_parts(region.difference(union))
    pts = np.array([h.representative_point().coords[0] for h in holes])
    assert len(pts) >= 4
    inside = inside_frames(sc.mirror, g["beta"], g["alpha"], sc.frame_ew, sc.frame_ns,
                           pts[:, 0], pts[:, 1], margin=0.0)
    assert not inside.any()
    # and the planner refuses to stop there
    assert make_plan(sc, rig).coverage.iterations == 2


def test_planner_gives_up_loudly_when_it_cannot_cover(rig, monkeypatch):
    monkeypatch.setattr(planner, "MAX_ITERATIONS", 1)
    sc = load_scene(ROOT / "scenes" / "full_disk.toml")
    with pytest.raises(InputError) as exc:
        make_plan(sc, rig)
    msg = str(exc.value)
    assert msg.startswith(f"{sc.path}:region: could not cover the region after 1 iterations (")
    assert msg.endswith(" deg^2 uncovered; unreachable targets?)")


def test_rotated_45_degree_mirror_box_is_covered(tmp_path, rig):
    # y45 turns the image by up to ~alpha: frames at the box edges are rotated ~10 deg
    sc = scene_file(tmp_path, 'kind = "box"\new_min_deg = -10\new_max_deg = 10\n'
                    'ns_min_deg = -8\nns_max_deg = 8', mirror="y45", frame=3.0, overlap=0.05)
    p = make_plan(sc, rig)
    rot = np.degrees([f.rotation for f in p.frames])
    assert np.abs(rot).max() > 5.0
    assert p.coverage.iterations > 1
    g = np.arange(-10.0, 10.0 + 1e-9, 0.1)
    ew, ns = (a.ravel() for a in np.meshgrid(D(g), D(np.arange(-8.0, 8.0 + 1e-9, 0.1))))
    inside = inside_frames(sc.mirror, [f.beta for f in p.frames], [f.alpha for f in p.frames],
                           sc.frame_ew, sc.frame_ns, ew, ns)
    assert inside.any(axis=1).all()


# ----------------------------------------------------------------------------- left out

def test_full_disk_frames_all_touch_the_disk_and_the_left_out_see_only_space(disk_plan):
    sc = disk_plan.scene
    u = np.linspace(-0.5, 0.5, 41)
    de, dn = (a.ravel() for a in np.meshgrid(u * sc.frame_ew, u * sc.frame_ns))
    dirs = np.stack([np.ones_like(de), -np.tan(de), np.tan(dn)], -1)
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)

    def earth_pixels(beta, alpha):
        n = sc.mirror.normal(np.asarray(beta), np.asarray(alpha))
        img = dirs[None] - 2 * np.einsum("kj,fj->fk", dirs, n)[..., None] * n[:, None, :]
        return cov.hits_earth(img).sum(axis=1)

    img = [f for f in disk_plan.frames if f.kind == "image"]
    space = [f for f in disk_plan.frames if f.kind == "space"]
    assert (earth_pixels([f.beta for f in img], [f.alpha for f in img]) > 0).all()
    assert (earth_pixels([f.beta for f in space], [f.alpha for f in space]) == 0).all()
    # candidates on the final grid that were not visited see no Earth at all
    c = disk_plan.coverage
    g_ew, g_ns, _ = grid.grid_centres(disk_plan.region.bounds, sc.frame_ew, sc.frame_ns,
                                  c.step_ew, c.step_ns, "x")
    kept = {(round(f.ew, 12), round(f.ns, 12)) for f in img}
    out = [(e, n) for e, n in zip(g_ew, g_ns) if (round(e, 12), round(n, 12)) not in kept]
    assert len(out) == disk_plan.left_out == 4
    b, a = sc.mirror.inverse(np.array(out)[:, 0], np.array(out)[:, 1])
    assert (earth_pixels(b, a) == 0).all()
    assert disk_plan.left_out_why == {"sees only space": 4}


def test_sector_frames_all_touch_the_sector_and_cover_it(sector_plan):
    sc = sector_plan.scene
    reg = sc.region
    lat, lon = np.meshgrid(np.linspace(reg.lat_min, reg.lat_max, 120),
                           np.linspace(reg.lon_min, reg.lon_max, 120))
    los, visible = cov.geodetic_los(lat.ravel(), lon.ravel(), sc.sub_lon)
    assert visible.all()
    ew, ns = cov.optical_angles(los)
    fr = sector_plan.frames
    inside = inside_frames(sc.mirror, [f.beta for f in fr], [f.alpha for f in fr],
                           sc.frame_ew, sc.frame_ns, ew, ns)
    assert inside.any(axis=1).all()   # every sampled sector point is seen
    assert inside.any(axis=0).all()   # every frame sees some of the sector
    assert sector_plan.left_out == 1 and sector_plan.left_out_why == {"outside the sector": 1}


def test_sector_beyond_the_limb_is_refused(tmp_path, rig):
    sc = scene_file(tmp_path, 'kind = "sector"\nsub_lon_deg = 0\nlat_min_deg = 10\n'
                    'lat_max_deg = 20\nlon_min_deg = 70\nlon_max_deg = 100')
    with pytest.raises(InputError) as exc:
        make_plan(sc, rig)
    assert str(exc.value) == (f"{sc.path}:region: sector extends beyond the Earth's limb seen "
                              f"from sub_lon_deg = 0; keep it on the visible disk")


def test_space_look_that_sees_the_earth_is_refused(tmp_path, rig):
    sc = scene_file(tmp_path, 'kind = "full_disk"\nsub_lon_deg = 0',
                    extra="[scan]\nspace_looks_deg = [[10.5, 0.0], [9.0, 0.0]]\n")
    with pytest.raises(InputError) as exc:
        make_plan(sc, rig)
    assert str(exc.value) == (f"{sc.path}:scan.space_looks_deg[1]: space look at ew 9 deg, ns 0 "
                              f"deg sees the Earth; a space look must see only space")


# ----------------------------------------------------------------------------- frames

@pytest.mark.parametrize("name,frames,image,left_out,candidates", [
    ("full_disk", 98, 96, 4, 100), ("sector", 19, 19, 1, 20), ("point", 20, 20, 0, 1),
    ("calibration_grid", 126, 126, 0, 63)])
def test_shipped_scene_frame_counts(rig, name, frames, image, left_out, candidates):
    p = make_plan(load_scene(ROOT / "scenes" / f"{name}.toml"), rig)
    assert len(p.frames) == frames
    assert sum(f.kind == "image" for f in p.frames) == image
    assert p.left_out == left_out and p.candidates == candidates
    assert [f.index for f in p.frames] == list(range(frames))


def test_targets_round_trip_and_branches_are_continuous(disk_plan, rig):
    sc = disk_plan.scene
    fr = disk_plan.frames
    b = np.array([f.beta for f in fr])
    a = np.array([f.alpha for f in fr])
    fw = sc.mirror.forward(b, a)
    np.testing.assert_allclose(fw.ew, [f.ew for f in fr], atol=1e-12)
    np.testing.assert_allclose(fw.ns, [f.ns for f in fr], atol=1e-12)
    np.testing.assert_allclose(np.degrees(fw.rotation), np.degrees([f.rotation for f in fr]), atol=1e-9)
    img = [f for f in fr if f.kind == "image"]
    db = np.abs(np.diff([f.beta for f in img]))
    da = np.abs(np.diff([f.alpha for f in img]))
    # neighbours on the grid are < 1.75 deg apart optically; mechanical steps are smaller
    # (the other inverse branch is tens of degrees away): no branch flips along the scan
    assert np.degrees(db).max() < 1.5 and np.degrees(da).max() < 8.0
    assert np.degrees(da[[f.row == g.row for f, g in zip(img, img[1:])]]).max() < 0.9
    # steps are the rig's conversion of the mechanical angles
    ax = rig.axes["ns"]
    assert [f.steps_ns for f in fr] == [int(round(f.beta * ax.steps_per_rad)) for f in fr]


def test_serpentine_rows_north_to_south_alternating(disk_plan):
    img = [f for f in disk_plan.frames if f.kind == "image"]
    rows = [f.row for f in img]
    assert rows == sorted(rows) and rows[0] == 0 and rows[-1] == 9
    for r in range(10):
        ew = [f.ew for f in img if f.row == r]
        assert ew == sorted(ew, reverse=bool(r % 2))
    ns = [img[[f.row for f in img].index(r)].ns for r in range(10)]
    assert ns == sorted(ns, reverse=True)


def test_repeats_alternate_direction(tmp_path, rig):
    sc = scene_file(tmp_path, 'kind = "box"\new_min_deg = -3\new_max_deg = 3\nns_min_deg = -2\n'
                    'ns_max_deg = 2', extra="[scan]\nrepeats = 3\n")
    p = make_plan(sc, rig)
    n = len(p.frames) // 3
    first = [(f.ew, f.ns) for f in p.frames[:n]]
    assert [(f.ew, f.ns) for f in p.frames[n:2 * n]] == first[::-1]
    assert [(f.ew, f.ns) for f in p.frames[2 * n:]] == first
    assert [f.repeat for f in p.frames] == [0] * n + [1] * n + [2] * n


# ----------------------------------------------------------------------------- timing

def test_trapezoidal_move_times():
    np.testing.assert_allclose(move_time([0, 1000, 4000, 44000, -44000], 40000, 400000),
                               [0.0, 0.1, 0.2, 1.2, 1.2], rtol=1e-12)


def _seen_done(t, opt=None):
    """When the engine sees a move of profile time t done: it sleeps predict_margin of it,
    then polls every poll_s (EngineOptions); with the whole profile predicted (margin 1), one
    poll just after its end (ARRIVAL_GUARD_S); 0 for no move."""
    from bench.run.engine import EngineOptions
    from bench.scene.estimate import ARRIVAL_GUARD_S

    o = opt or EngineOptions()
    t = np.asarray(t, dtype=float)
    if o.predict_moves and o.predict_margin >= 1.0:
        return np.where(t > 0, t + ARRIVAL_GUARD_S, 0.0)
    first = o.predict_margin * t
    return np.where(t > 0, first + o.poll_s * np.ceil((t - first) / o.poll_s - 1e-9), 0.0)


def _slew_on_bus(t_ns, t_ew, cmds):
    """A move's slew as the estimate counts it beside the bus: the engine commands ns, then
    ew (``cmds``: each command's seconds, BusCost), each drive starting when its command is
    answered; with the whole profile predicted it polls once at the later end
    (+ ARRIVAL_GUARD_S). The commands and the poll are bus time; the slew is the rest, so an
    ns profile running while the ew command is on the wire is counted once, in the bus."""
    from bench.scene.estimate import ARRIVAL_GUARD_S

    c_ns, c_ew = cmds
    if not (t_ns or t_ew):
        return 0.0
    end = max(c_ns + t_ns, c_ns + c_ew + t_ew) + ARRIVAL_GUARD_S
    return max(end, c_ns + c_ew) - (c_ns + c_ew)


def test_duration_is_slews_plus_settle_plus_overhead(disk_plan, rig):
    from bench.scene.buscost import BusCost

    fr = disk_plan.frames
    sn = np.array([0] + [f.steps_ns for f in fr])
    se = np.array([0] + [f.steps_ew for f in fr])
    t_ns, t_ew = move_time(np.diff(sn), 40000, 400000), move_time(np.diff(se), 40000, 400000)
    profile = np.maximum(t_ns, t_ew)
    cost = BusCost(rig)
    cmds = [cost.move_commands((f.steps_ns, f.steps_ew)) for f in fr]
    assert all(c == pytest.approx([1e-3, 1e-3]) for c in cmds)  # Modbus TCP: one latency each
    slew = sum(_slew_on_bus(a, b, c) for a, b, c in zip(t_ns, t_ew, cmds))
    assert disk_plan.slew_s == pytest.approx(slew, rel=1e-12)
    # the predicted poll adds ARRIVAL_GUARD_S per move; a move whose ns leg is the longer one
    # overlaps the ew command's 1 ms (counted in the bus time, not twice)
    overlap = sum(min(1e-3, max(0.0, a - b)) for a, b in zip(t_ns, t_ew) if a or b)
    assert overlap > 0.0
    assert disk_plan.slew_s == pytest.approx(_seen_done(profile).sum() - overlap, rel=1e-12)
    assert profile.sum() - 1e-3 * len(fr) < disk_plan.slew_s <= profile.sum() + 0.002 * len(fr)
    assert disk_plan.settle_s == pytest.approx(98 * 0.02, rel=1e-12)  # the dwell rule
    assert disk_plan.settle_sd_s == 0.0
    assert disk_plan.overhead_s == 0.0  # a simulated clock does not move during transactions
    # the bus: per frame the two move commands, one status poll, and after the dwell one paired
    # read: the encoders' read and the truth reading side by side on their own lines (the
    # ELCOMAT's command sent as the E/W encoder samples), until the later ends
    bus = sum(sum(c) + cost.status_poll((f.steps_ns, f.steps_ew)) + cost.paired_read(f.ew, f.ns)
              for f, c in zip(fr, cmds))
    f0 = fr[0]
    assert cost.truth_start_at() is not None
    assert max(cost.encoder_read(), cost.truth_read(f0.ew, f0.ns)) <= cost.paired_read(f0.ew, f0.ns) \
        < cost.encoder_read() + cost.truth_read(f0.ew, f0.ns)
    assert disk_plan.bus_s == pytest.approx(bus, rel=1e-12)
    assert disk_plan.estimated_duration_s == pytest.approx(slew + 1.96 + bus, rel=1e-12)
    assert 15.0 < disk_plan.estimated_duration_s < 30.0


def test_frame_overhead_defaults_by_clock_and_is_counted(tmp_path):
    real = copy.deepcopy(DEFAULT_RIG)
    real.update(simulated=False, clock="real")
    real.pop("bus")
    assert rig_from_dict(real, "real.toml").frame_overhead_s == 0.005
    assert load_rig(None).frame_overhead_s == 0.0
    sc = load_scene(ROOT / "scenes" / "full_disk.toml")
    given = copy.deepcopy(DEFAULT_RIG)
    given["frame_overhead_s"] = 0.01
    p0, p1 = make_plan(sc, load_rig(None)), make_plan(sc, rig_from_dict(given, "o.toml"))
    assert p1.overhead_s == pytest.approx(0.01 * len(p1.frames))
    assert p1.estimated_duration_s - p0.estimated_duration_s == pytest.approx(p1.overhead_s)


def test_sweep_settles_only_at_row_starts_and_is_faster(tmp_path, rig):
    box = 'kind = "box"\new_min_deg = -6\new_max_deg = 6\nns_min_deg = -4\nns_max_deg = 4'
    step = make_plan(scene_file(tmp_path, box, extra="[settle]\ndwell_s = 0.05\n"), rig)
    sweep = make_plan(scene_file(tmp_path, box, extra='[scan]\npattern = "sweep"\n'
                                 '[settle]\ndwell_s = 0.05\n'), rig)
    assert [(f.ew, f.ns) for f in sweep.frames] == [(f.ew, f.ns) for f in step.frames]
    rows = [f.row for f in sweep.frames]
    assert [f.settle for f in sweep.frames] == [i == 0 or rows[i] != rows[i - 1] for i in range(len(rows))]
    assert sum(f.settle for f in sweep.frames) == len(set(rows)) == 5
    # one standing settle, before the first row; every other row is entered by a flying
    # turnaround, whose dwell is held inside the turnaround (bench.scene.sweep.turnaround)
    assert sweep.settle_s == pytest.approx(0.05) and step.settle_s == pytest.approx(len(rows) * 0.05)
    assert all(sw.reverses_into(a, b) for a, b in zip(sweep.rows, sweep.rows[1:]))
    assert sweep.estimated_duration_s < 0.6 * step.estimated_duration_s


# ----------------------------------------------------------------------------- limits

def test_check_limits_names_the_first_offending_frame(disk_plan):
    d = dict(DEFAULT_RIG)
    d["axes"] = {**DEFAULT_RIG["axes"], "ns": {**DEFAULT_RIG["axes"]["ns"], "soft_limits_deg": [-5.0, 5.0]}}
    tight = rig_from_dict(d, "tight.toml")
    first = next(f for f in disk_plan.frames if abs(f.beta) > D(5.0))
    with pytest.raises(InputError) as exc:
        disk_plan.check_limits(tight)
    assert str(exc.value) == (
        f"tight.toml:axes.ns.soft_limits_deg: frame {first.index} (target ew "
        f"{math.degrees(first.ew):.4f} deg, ns {math.degrees(first.ns):.4f} deg) needs the ns axis "
        f"at beta = {math.degrees(first.beta):.4f} deg, beyond its soft limits [-5, 5] deg")
    assert first.index == 2
    disk_plan.check_limits(load_rig(None))  # the default rig's +-15 deg holds the whole disk


def test_grid_guard_bounds_sectors_by_the_disk_before_planning(tmp_path):
    with pytest.raises(InputError) as exc:
        scene_file(tmp_path, 'kind = "sector"\nsub_lon_deg = 0\nlat_min_deg = -1\nlat_max_deg = 1\n'
                   'lon_min_deg = -1\nlon_max_deg = 1', frame=0.05)
    # the Earth disk's 17.4 deg bounding box in 0.045 deg steps: 387 x 387
    assert str(exc.value) == (f"{tmp_path / 's.toml'}:frame: plan would have about 149769 frames "
                              f"(149769 x 1 repeats), more than the limit of 100000; use larger "
                              f"frames, a smaller region, fewer repeats or space looks")


def test_planner_grid_guard_backs_up_the_estimate(tmp_path, rig, monkeypatch):
    sc = scene_file(tmp_path, 'kind = "box"\new_min_deg = -10\new_max_deg = 10\nns_min_deg = -8\n'
                    'ns_max_deg = 8', frame=1.0)
    monkeypatch.setattr(grid, "MAX_FRAMES", 300)
    with pytest.raises(InputError) as exc:
        make_plan(sc, rig)
    # (20 - 1)/0.9 -> 23 columns, (16 - 1)/0.9 -> 18 rows
    assert str(exc.value) == (f"{sc.path}:frame: plan would need 23 x 18 = 414 candidate frames, "
                              f"more than the limit of 300; use larger frames")


def test_point_and_grid_frames_sit_on_their_targets(rig):
    p = make_plan(load_scene(ROOT / "scenes" / "calibration_grid.toml"), rig)
    ew = sorted({round(math.degrees(f.ew), 9) for f in p.frames})
    ns = sorted({round(math.degrees(f.ns), 9) for f in p.frames})
    assert ew == [round(-10.5 + 2.625 * i, 9) for i in range(9)]
    assert ns == [round(-9.5 + 19 / 6 * i, 9) for i in range(7)]
    pt = make_plan(load_scene(ROOT / "scenes" / "point.toml"), rig)
    assert {(round(math.degrees(f.ew), 12), round(math.degrees(f.ns), 12)) for f in pt.frames} == {(3.0, -4.5)}
    # one move to the point, then 19 repeats standing on it (no move, seen at once); the ns
    # leg is the longer one, so it overlaps the ew command's bus time (1 ms on Modbus TCP)
    from bench.scene.buscost import BusCost

    f0 = pt.frames[0]
    t_ns, t_ew = float(move_time(f0.steps_ns, 4e4, 4e5)), float(move_time(f0.steps_ew, 4e4, 4e5))
    assert t_ns > t_ew + 1e-3
    cmds = BusCost(rig).move_commands((f0.steps_ns, f0.steps_ew))
    assert pt.slew_s == pytest.approx(_slew_on_bus(t_ns, t_ew, cmds))
    assert pt.slew_s == pytest.approx(float(_seen_done(t_ns)) - cmds[1])


def _sequential(mirror, ew, ns, start):
    out, near = [], start
    for e, n in zip(ew, ns):
        b, a = mirror.inverse(np.array([e]), np.array([n]), near=near)
        out.append((b[0], a[0]))
        if np.isfinite(b[0]):
            near = (b[0], a[0])
    return np.array(out)


def test_vectorised_branch_chain_equals_the_sequential_definition(disk_plan):
    sc = disk_plan.scene
    img = [f for f in disk_plan.frames if f.kind == "image"]
    ew, ns = np.array([f.ew for f in img]), np.array([f.ns for f in img])
    want = _sequential(sc.mirror, ew, ns, (0.0, 0.0))
    got = np.column_stack(grid.inverse_chain(sc.mirror, ew, ns, (0.0, 0.0)))
    np.testing.assert_array_equal(got, want)
    # started on the far branch (beta ~ -176 deg, alpha ~ 179 deg), the chain stays there
    far = grid.inverse_chain(sc.mirror, ew, ns, (math.pi, math.pi))
    np.testing.assert_array_equal(np.column_stack(far), _sequential(sc.mirror, ew, ns, (math.pi, math.pi)))
    assert (np.abs(np.degrees(far[1])) > 170).all()
    fw = sc.mirror.forward(*far)
    np.testing.assert_allclose(fw.ew, ew, atol=1e-12)
    # an unreachable target in the middle is NaN and does not break the chain after it
    ew2, ns2 = ew[:6].copy(), ns[:6].copy()
    ew2[3] = D(120.0)  # behind the target plane: no solution
    got = np.column_stack(grid.inverse_chain(sc.mirror, ew2, ns2, (0.0, 0.0)))
    assert np.isnan(got[3]).all()
    np.testing.assert_array_equal(got, _sequential(sc.mirror, ew2, ns2, (0.0, 0.0)))


def test_region_beyond_the_mirrors_reach_is_unreachable_error(tmp_path, rig):
    from bench.errors import UnreachableError

    sc = scene_file(tmp_path, 'kind = "box"\new_min_deg = 80\new_max_deg = 89\nns_min_deg = -2\n'
                    'ns_max_deg = 2', mirror="y45", frame=4.0)
    with pytest.raises(InputError, match="ew.soft_limits_deg: the region of "):
        make_plan(sc, rig)  # the default rig's limits refuse it from its bounds
    d = copy.deepcopy(DEFAULT_RIG)
    for role in ("ns", "ew"):
        d["axes"][role]["soft_limits_deg"] = [-180.0, 180.0]
    with pytest.raises(UnreachableError) as exc:
        make_plan(sc, rig_from_dict(d, "wide.toml"))
    msg = str(exc.value)
    assert msg.startswith(f"{sc.path}:region: the region is not covered and ")
    assert "frame(s) are beyond the mirror's reach, e.g. ew " in msg


# ------------------------------------------------------------- regions narrower than a frame

def test_box_a_little_smaller_than_a_frame_is_covered(tmp_path, rig):
    """A box at most one frame across whose single frame's footprint (distorted off-axis)
    misses a sliver: shrinking the step must be able to add frames (it once could not:
    frames_along gave 1 for any width up to a frame, 25 iterations, "could not cover")."""
    sc = scene_file(tmp_path, 'kind = "box"\new_min_deg = -0.5\new_max_deg = 0.68\n'
                    'ns_min_deg = -5.26\nns_max_deg = -3.32', frame=1.96, overlap=0.02)
    plan = make_plan(sc, rig)
    assert plan.coverage.complete and plan.coverage.iterations > 1
    assert len(plan.frames) >= 2
    _assert_box_covered(sc, plan, -0.5, 0.68, -5.26, -3.32)


def _assert_box_covered(sc, plan, ew0, ew1, ns0, ns1):
    """Independent check: sample points of the box, each inside some frame's footprint."""
    g_ew, g_ns = np.meshgrid(np.linspace(D(ew0), D(ew1), 25), np.linspace(D(ns0), D(ns1), 25))
    beta = np.array([f.beta for f in plan.frames])
    alpha = np.array([f.alpha for f in plan.frames])
    inside = inside_frames(sc.mirror, beta, alpha, sc.frame_ew, sc.frame_ns,
                           g_ew.ravel(), g_ns.ravel(), margin=1e-9)
    assert inside.any(axis=1).all()


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(frame=st.floats(0.5, 2.0), overlap=st.floats(0.0, 0.3),
       w=st.floats(0.5, 1.0), h=st.floats(0.5, 1.0),
       c_ew=st.floats(-9.0, 9.0), c_ns=st.floats(-8.0, 8.0))
def test_boxes_up_to_one_frame_across_are_covered(tmp_path_factory, rig, frame, overlap, w, h,
                                                  c_ew, c_ns):
    frame, overlap = round(frame, 3), round(overlap, 2)
    ew0, ew1 = round(c_ew - w * frame / 2, 4), round(c_ew + w * frame / 2, 4)
    ns0, ns1 = round(c_ns - h * frame / 2, 4), round(c_ns + h * frame / 2, 4)
    sc = scene_file(tmp_path_factory.mktemp("narrow"),
                    f'kind = "box"\new_min_deg = {ew0}\new_max_deg = {ew1}\n'
                    f'ns_min_deg = {ns0}\nns_max_deg = {ns1}', frame=frame, overlap=overlap)
    plan = make_plan(sc, rig)  # no "could not cover": InputError would fail the test
    assert plan.coverage.complete
    _assert_box_covered(sc, plan, ew0, ew1, ns0, ns1)


# ------------------------------------------------------------- refused from the bounds

@pytest.mark.timeout(120)
@pytest.mark.parametrize("edge,frame", [(89.0, 0.7), (89.0, 2.0), (60.0, 1.0), (45.0, 5.0)])
def test_a_box_beyond_the_soft_limits_is_refused_before_any_frame_is_built(
        tmp_path, rig, monkeypatch, edge, frame):
    """Refused from the region's bounds: no grid, no footprint, no frame (a +-89 deg box of
    0.7 deg frames once planned ~94 000 candidates, 34 s and 0.9 GB, before being refused)."""
    built = []
    monkeypatch.setattr(grid, "grid_centres", lambda *a, **k: built.append(a) or pytest.fail("grid"))
    monkeypatch.setattr(grid, "poses_footprints", lambda *a: pytest.fail("footprints"))
    monkeypatch.setattr(planner, "Frame", lambda *a: pytest.fail("frame built"))
    sc = scene_file(tmp_path, f'kind = "box"\new_min_deg = {-edge}\new_max_deg = {edge}\n'
                    f'ns_min_deg = {-edge}\nns_max_deg = {edge}', frame=frame, overlap=0.1)
    with pytest.raises(InputError) as exc:
        make_plan(sc, rig)
    assert str(exc.value).startswith("<default simulated rig>:axes.")
    assert "soft_limits_deg: the region of" in str(exc.value) and built == []


def test_regions_within_the_limits_pass_the_bounds_check(tmp_path, rig):
    """The check refuses only what the full plan would: the shipped area scenes and a box
    whose edge frames come within a frame of the limits plan as before."""
    for name in ("full_disk", "sector"):
        sc = load_scene(ROOT / "scenes" / f"{name}.toml")
        planner._refuse_from_bounds(sc, rig, region_geometry(sc), (0.0, 0.0))
    # ns -22.5 deg optical needs beta ~ -15.6 deg: the edge frames are beyond the limits, the
    # frames that could cover the ring (a frame inside) are not all: left to the full check
    sc = scene_file(tmp_path, 'kind = "box"\new_min_deg = -2\new_max_deg = 2\n'
                    'ns_min_deg = -22.5\nns_max_deg = 2', frame=2.0)
    planner._refuse_from_bounds(sc, rig, region_geometry(sc), (0.0, 0.0))
    with pytest.raises(InputError, match="soft_limits_deg: frame "):
        make_plan(sc, rig).check_limits(rig)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ew0=st.floats(-89.0, 80.0), w=st.floats(0.5, 178.0), ns0=st.floats(-89.0, 80.0),
       h=st.floats(0.5, 178.0), frame=st.floats(0.5, 20.0))
def test_the_bounds_check_refuses_only_boxes_the_full_plan_refuses(tmp_path_factory, rig, ew0, w,
                                                                    ns0, h, frame):
    """Whatever the bounds check refuses, a frame of the plan would need beyond the soft
    limits: some frame centre within half a frame of a refused ring point is beyond them."""
    ew0, ns0, frame = round(ew0, 3), round(ns0, 3), round(frame, 3)
    ew1, ns1 = min(89.0, round(ew0 + w, 3)), min(89.0, round(ns0 + h, 3))
    sc = scene_file(tmp_path_factory.mktemp("b"), f'kind = "box"\new_min_deg = {ew0}\n'
                    f'ew_max_deg = {ew1}\nns_min_deg = {ns0}\nns_max_deg = {ns1}', frame=frame)
    region = region_geometry(sc)
    try:
        planner._refuse_from_bounds(sc, rig, region, (0.0, 0.0))
    except planner.UnreachableError:
        return
    except InputError as exc:
        m = re.search(r"reaches ew (\S+) deg, ns (\S+) deg", str(exc))
        e, n = D(float(m.group(1))), D(float(m.group(2)))
        # every centre within half a frame of that point (the frames that could cover it)
        g = np.linspace(-0.5, 0.5, 11)
        ce, cn = (a.ravel() for a in np.meshgrid(e + g * sc.frame_ew, n + g * sc.frame_ns))
        b, a = grid.inverse(sc.mirror, ce, cn, (0.0, 0.0))
        lim_ns, lim_ew = rig.axes["ns"].soft_limits, rig.axes["ew"].soft_limits
        beyond = ~((b >= lim_ns[0]) & (b <= lim_ns[1]) & (a >= lim_ew[0]) & (a <= lim_ew[1]))
        assert beyond.all(), (m.group(0), np.degrees(b), np.degrees(a))


def test_frames_of_a_finer_pass_times_repeats_count_towards_the_limit(tmp_path, rig, monkeypatch):
    """The load-time count is of the first pass's grid: 1 frame for a box a little smaller
    than a frame, x 100 000 repeats, at the limit. Its second, finer pass has 2 frames: the
    plan (200 000 frames) is refused before any Frame is built."""
    monkeypatch.setattr(planner, "Frame", lambda *a: pytest.fail("frame built"))
    sc = scene_file(tmp_path, 'kind = "box"\new_min_deg = -0.5\new_max_deg = 0.68\n'
                    'ns_min_deg = -5.26\nns_max_deg = -3.32', frame=1.96, overlap=0.02,
                    extra="[scan]\nrepeats = 100000\n")
    with pytest.raises(InputError) as exc:
        make_plan(sc, rig)
    assert str(exc.value) == (f"{sc.path}:frame: plan would have 200000 frames ((2 + 0 space "
                              f"looks) x 100000 repeats), more than the limit of 100000; use "
                              f"larger frames, a smaller region, fewer repeats or space looks")


def write_scene(tmp_path, text):
    p = tmp_path / "scene.toml"
    p.write_text(text)
    return p


def test_planning_memory_per_frame_is_bounded(tmp_path, rig):
    """Structural: the footprint temporaries (K x 3 floats a frame, several times over) live
    one chunk at a time, so a plan's traced peak stays near what it keeps: under 2 KB a frame
    on a 13 456-frame box (benchmarks/sizes_bench.py prints the figure; was ~4.5 KB)."""
    import gc
    import tracemalloc

    sc = scene_file(tmp_path, 'kind = "box"\new_min_deg = -10\new_max_deg = 10\n'
                    'ns_min_deg = -10\nns_max_deg = 10', frame=0.2)
    make_plan(scene_file(tmp_path, 'kind = "point"\new_deg = 0\nns_deg = 0'), rig)  # imports
    # and the model's compiled kernels (arrays of MIN_POINTS or more): their first call JIT-
    # compiles (or loads from numba's cache), whose allocations are not the plan's
    from bench.model._accel import MIN_POINTS

    z = np.zeros(MIN_POINTS)
    sc.mirror.forward(z, z).los
    sc.mirror.inverse(z + 0.01, z + 0.01, near=(z, z))
    sc.mirror.inverse(z + 0.01, z + 0.01)
    gc.collect()
    tracemalloc.start()
    try:
        plan = make_plan(sc, rig)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(plan.frames) > 10_000
    assert peak / len(plan.frames) < 2048, peak / len(plan.frames)
