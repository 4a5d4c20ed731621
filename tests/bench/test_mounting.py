"""The imager's mounting on the satellite as a rig rotation (`mounting_deg = [roll, pitch,
yaw]`, R = Rz(yaw) Ry(pitch) Rx(roll) about (east, north, nadir), mounting = R @ default):
config validation, the Earth disk and sectors it moves, the plan it changes, ground errors."""
from __future__ import annotations

import copy
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import shapely

from bench.scene import coverage as cov
from bench import model
from bench.cli import main
from bench.analysis.compare import compare_frame, ground_error_km
from bench.scene.config import DEFAULT_MOUNTING, DEFAULT_RIG, load_rig, load_scene, mounting_matrix, \
    rig_from_dict
from bench.errors import InputError
from bench.scene.planner import make_plan

ROOT = Path(__file__).resolve().parents[2]
FULL_DISK = ROOT / "scenes" / "full_disk.toml"
SECTOR = ROOT / "scenes" / "sector.toml"
HALF = math.radians(0.5)


def mounted_rig(roll=0.0, pitch=0.0, yaw=0.0):
    d = copy.deepcopy(DEFAULT_RIG)
    d["mounting_deg"] = [roll, pitch, yaw]
    return rig_from_dict(d, "mounted.toml")


def outline(poly):
    x, y = np.asarray(poly.exterior.coords).T
    return x[:-1], y[:-1]  # shapely repeats the first vertex at the end


@pytest.fixture(scope="module")
def default_plan():
    return make_plan(load_scene(FULL_DISK), load_rig(None))


@pytest.fixture(scope="module")
def roll_plan():
    return make_plan(load_scene(FULL_DISK), mounted_rig(roll=0.5))


# ---------------------------------------------------------------- the matrix and the config

def test_zero_mounting_is_the_default_matrix_itself():
    assert load_rig(None).mounting is DEFAULT_MOUNTING
    assert mounted_rig(0, 0, 0).mounting is DEFAULT_MOUNTING
    assert mounted_rig(0, 0, 0).mounting_deg == (0.0, 0.0, 0.0)
    assert np.array_equal(np.asarray(DEFAULT_MOUNTING), model.DEFAULT_MOUNTING)


def test_matrix_convention_rz_ry_rx_times_default():
    r, p, y = np.radians([1.0, -2.0, 3.0])
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    want = rz @ ry @ rx @ model.DEFAULT_MOUNTING
    got = np.asarray(mounted_rig(1.0, -2.0, 3.0).mounting)
    assert np.max(np.abs(got - want)) < 1e-15
    assert np.max(np.abs(got @ got.T - np.eye(3))) < 1e-15
    assert np.isclose(np.linalg.det(got), np.linalg.det(model.DEFAULT_MOUNTING), atol=1e-15)


def test_rig_file_key_is_read(tmp_path):
    text = (ROOT / "rigs" / "sim.toml").read_text()
    p = tmp_path / "m.toml"
    p.write_text("mounting_deg = [0.25, -0.5, 1.0]\n" + text)
    rig = load_rig(p)
    assert rig.mounting_deg == (0.25, -0.5, 1.0)
    assert rig.mounting == mounting_matrix(*np.radians([0.25, -0.5, 1.0]))


@pytest.mark.parametrize("value, message", [
    ([1.0, 2.0], "must be an array of three numbers"),
    ("0 0 0", "must be an array of three numbers"),
    ([0.0, 10.5, 0.0], "must be in [-10, 10], got 10.5"),
    ([-11, 0, 0], "must be in [-10, 10], got -11"),
    ([0.0, float("nan"), 0.0], "must be a finite number"),
    ([0.0, float("inf"), 0.0], "must be a finite number"),
    ([0.0, 0.0, True], "must be a number"),
    ([0.0, "1", 0.0], "must be a number"),
])
def test_bad_mounting_is_an_input_error_naming_the_key(value, message):
    d = copy.deepcopy(DEFAULT_RIG)
    d["mounting_deg"] = value
    with pytest.raises(InputError) as e:
        rig_from_dict(d, "r.toml")
    assert e.value.where == "r.toml:mounting_deg"
    assert message in str(e.value)


@pytest.mark.parametrize("line, message", [
    ("mounting_deg = [0.0, 0.0, 12.0]", "must be in [-10, 10], got 12"),
    ("mounting_deg = [0.0, nan, 0.0]", "must be a finite number"),
    ("mounting_deg = 0.5", "must be an array of three numbers"),
])
def test_bad_mounting_in_a_rig_file_exits_2(capsys, tmp_path, line, message):
    p = tmp_path / "bad.toml"
    p.write_text(line + "\n" + (ROOT / "rigs" / "sim.toml").read_text())
    code = main(["plan", str(FULL_DISK), "--rig", str(p)])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert f"{p}:mounting_deg" in err and message in err
    assert "Traceback" not in err


# ---------------------------------------------------------------- the Earth disk moves

def test_roll_moves_the_disk_north_by_the_roll():
    x0, y0 = outline(cov.earth_disk())
    x1, y1 = outline(cov.earth_disk(mounting=mounted_rig(roll=0.5).mounting))
    # a roll about the east (mirror x) axis turns the (y, z) plane: ns shifts exactly
    assert abs((y1.mean() - y0.mean()) - HALF) < 1e-6
    assert np.max(np.abs((y1 - y0) - HALF)) < 1e-12
    assert abs(x1.mean() - x0.mean()) < 1e-6


def test_pitch_moves_the_disk_west_by_the_pitch():
    x0, y0 = outline(cov.earth_disk())
    x1, y1 = outline(cov.earth_disk(mounting=mounted_rig(pitch=0.5).mounting))
    assert abs((x1.mean() - x0.mean()) + HALF) < 1e-6
    assert np.max(np.abs((x1 - x0) + HALF)) < 1e-12
    assert abs(y1.mean() - y0.mean()) < 1e-6


def test_yaw_turns_the_disk_about_its_centre():
    x0, y0 = outline(cov.earth_disk())
    x1, y1 = outline(cov.earth_disk(mounting=mounted_rig(yaw=0.5).mounting))
    assert abs(x1.mean() - x0.mean()) < 1e-6 and abs(y1.mean() - y0.mean()) < 1e-6
    # on the target plane (tan ew, tan ns) a yaw about nadir is a plane rotation: every limb
    # point's polar angle turns by -yaw (the Earth turns +yaw in the satellite frame)
    a0 = np.arctan2(np.tan(y0), np.tan(x0))
    a1 = np.arctan2(np.tan(y1), np.tan(x1))
    d = (a1 - a0 + np.pi) % (2 * np.pi) - np.pi
    assert np.max(np.abs(d + HALF)) < 1e-12
    # the oblate disk's outline really changed (it is not a circle)
    assert np.max(np.abs(y1 - y0)) > 1e-4


def test_hits_earth_follows_the_mounting():
    m = mounted_rig(roll=0.5).mounting
    # just inside the default disk's south limb: off the rolled (north-shifted) disk
    x0, y0 = outline(cov.earth_disk())
    south = np.argmin(y0)
    ew, ns = x0[south], y0[south] + 0.5 * HALF
    los = cov.los_from_angles(ew, ns)
    assert cov.hits_earth(los) and not cov.hits_earth(los, m)
    assert bool(cov.hits_earth(los, m)) == bool(np.isfinite(model.earth_point(los, 0.0, m)[0]))
    x1, y1 = outline(cov.earth_disk(mounting=m))
    north = np.argmax(y1)
    los = cov.los_from_angles(x1[north], y1[north] - 0.5 * HALF)
    assert cov.hits_earth(los, m) and not cov.hits_earth(los)


# ---------------------------------------------------------------- sectors map consistently

@pytest.mark.parametrize("angles", [(0.5, 0.0, 0.0), (0.0, -0.7, 0.0), (0.0, 0.0, 0.5),
                                    (0.3, -0.4, 2.0)])
def test_sector_point_round_trips_through_earth_point(angles):
    m = mounted_rig(*angles).mounting
    sub = math.radians(104.7)
    lat = np.radians(np.linspace(20.0, 45.0, 11))
    lon = np.radians(np.linspace(105.0, 130.0, 11))
    los, visible = cov.geodetic_los(lat, lon, sub, m)
    assert visible.all()
    got_lat, got_lon = model.earth_point(los, sub, m)
    assert np.max(np.abs(got_lat - lat)) < 1e-9 and np.max(np.abs(got_lon - lon)) < 1e-9
    # with the wrong (default) mounting the same lines of sight land elsewhere
    wrong_lat, wrong_lon = model.earth_point(los, sub)
    assert np.nanmax(np.hypot(wrong_lat - lat, wrong_lon - lon)) > 1e-3


def test_sector_plan_targets_land_in_the_sector():
    rig = mounted_rig(roll=0.5, yaw=1.0)
    sc = load_scene(SECTOR)
    plan = make_plan(sc, rig)
    base = make_plan(sc, load_rig(None))
    reg = sc.region
    los, _ = cov.geodetic_los(np.array([reg.lat_min, reg.lat_max]),
                              np.array([reg.lon_min, reg.lon_max]), sc.sub_lon, rig.mounting)
    ew, ns = cov.optical_angles(los)
    # the region polygon is the mounted sector: its corners are vertices of it
    assert shapely.distance(plan.region.exterior, shapely.points(np.column_stack([ew, ns]))).max() < 1e-12
    assert not plan.region.equals_exact(base.region, 1e-6)
    img = [f for f in plan.frames if f.kind == "image"]
    centres = cov.los_from_angles(np.array([f.ew for f in img]), np.array([f.ns for f in img]))
    lat, lon = model.earth_point(centres, sc.sub_lon, rig.mounting)
    assert np.isfinite(lat).all()
    # every frame touches the sector; centres lie within a frame of it
    assert (np.degrees(lat) > 20.0 - 3.0).all() and (np.degrees(lat) < 45.0 + 3.0).all()
    assert all(shapely.intersects(p, plan.region) for p, f in zip(plan.footprints, plan.frames)
               if f.kind == "image")


# ---------------------------------------------------------------- the full-disk plan

def test_default_mounting_reproduces_the_full_disk_plan(default_plan):
    again = make_plan(load_scene(FULL_DISK), mounted_rig(0, 0, 0))
    assert len(default_plan.frames) == 98 and len(again.frames) == 98
    assert [(f.ew, f.ns, f.steps_ns, f.steps_ew, f.kind) for f in again.frames] == \
        [(f.ew, f.ns, f.steps_ns, f.steps_ew, f.kind) for f in default_plan.frames]
    assert again.left_out_why == default_plan.left_out_why
    assert again.region.equals_exact(cov.earth_disk(), 0.0)


def image(plan):
    fr = [(f, p) for f, p in zip(plan.frames, plan.footprints) if f.kind == "image"]
    return [f for f, _ in fr], [p for _, p in fr]


def test_roll_moves_the_planned_grid_north_and_changes_what_is_left_out(default_plan,
                                                                        roll_plan):
    disk = cov.earth_disk(mounting=mounted_rig(roll=0.5).mounting)
    assert roll_plan.region.equals_exact(disk, 0.0)
    x, y = outline(roll_plan.region)
    x0, y0 = outline(default_plan.region)
    assert abs((y.mean() - y0.mean()) - HALF) < 1e-6
    img0, _ = image(default_plan)
    img1, fp1 = image(roll_plan)
    # the grid is centred on the region's bounds: it moves north by the roll
    assert abs(np.mean([f.ns for f in img0])) < 1e-12
    assert abs(np.mean([f.ns for f in img1]) - HALF) < 1e-9
    assert abs(np.mean([f.ew for f in img1])) < 1e-9
    # off-centre footprints are distorted more: the rolled disk needs one more grid shrink
    # (11 rows instead of 10), so more candidates and more frames that see only space
    assert (default_plan.candidates, default_plan.left_out_why, len(img0)) == \
        (100, {"sees only space": 4}, 96)
    assert (roll_plan.candidates, roll_plan.left_out_why, len(img1)) == \
        (121, {"sees only space": 12}, 109)
    assert roll_plan.coverage.iterations == default_plan.coverage.iterations + 1
    assert roll_plan.coverage.complete
    assert len(np.unique(np.round([f.ns for f in img1], 12))) == 11
    # every kept frame sees the rolled disk (not merely touches its outline)
    assert all(shapely.area(shapely.intersection(p, disk)) > 0 for p in fp1)
    # the space looks are checked against the rolled disk too, and still clear it
    assert sorted(f.ew for f in roll_plan.frames if f.kind == "space") == \
        [math.radians(-10.5), math.radians(10.5)]


def test_pitch_moves_every_frame_west_and_keeps_frames_the_default_disk_misses(default_plan):
    rig = mounted_rig(pitch=0.5)
    plan = make_plan(load_scene(FULL_DISK), rig)
    disk = cov.earth_disk(mounting=rig.mounting)
    img0, _ = image(default_plan)
    img1, fp1 = image(plan)
    assert len(plan.frames) == 98 and len(img1) == len(img0) == 96
    # same grid, moved west by the pitch (the bounds move exactly, the extent not at all)
    assert max(abs(a.ew - HALF - b.ew) for a, b in zip(img0, img1)) < 1e-9
    assert max(abs(a.ns - b.ns) for a, b in zip(img0, img1)) < 1e-12
    assert all(shapely.area(shapely.intersection(p, disk)) > 0 for p in fp1)
    # frames at the west limb see Earth only as mounted: with the default disk they would
    # have been left out as seeing only space
    assert sum(1 for p in fp1 if not shapely.intersects(p, default_plan.region)) == 4
    # the mechanical targets follow the optical ones (the mirror model is unchanged)
    mirror = plan.scene.mirror
    f = mirror.forward(np.array([fr.beta for fr in img1]), np.array([fr.alpha for fr in img1]))
    ew, _ = model.scan_angles(np.asarray(f.los))
    assert np.max(np.abs(ew - np.array([fr.ew for fr in img1]))) < 1e-9


def test_space_look_seeing_the_moved_earth_is_refused(tmp_path):
    sc = load_scene(FULL_DISK)
    # the scene's west look (ew -10.5 deg, a 2 deg frame) clears the default disk (limb at
    # 8.7 deg) but not a disk pitched 3 deg west (limb near -11.7 deg)
    look = (math.radians(-10.5), 0.0)
    sc = dataclasses.replace(sc, space_looks=(look,))
    make_plan(sc, load_rig(None))  # fine on the default mounting
    with pytest.raises(InputError, match="sees the Earth"):
        make_plan(sc, mounted_rig(pitch=3.0))


# ---------------------------------------------------------------- ground errors

def test_ground_error_uses_the_mounting():
    m = mounted_rig(roll=0.5, pitch=-0.3, yaw=1.0).mounting
    sub = math.radians(104.7)
    los_a, _ = cov.geodetic_los(np.radians([30.0]), np.radians([110.0]), sub, m)
    los_b, _ = cov.geodetic_los(np.radians([30.01]), np.radians([110.0]), sub, m)
    km = ground_error_km(los_a, los_b, sub, m)
    # 0.01 deg of latitude on the mean sphere: 1.1119 km
    assert abs(float(km[0]) - 6371.0088 * math.radians(0.01)) < 1e-6
    assert abs(float(ground_error_km(los_a, los_b, sub)[0]) - float(km[0])) > 1e-4
    mirror = model.Mirror.planar()
    ew, ns = (float(v[0]) for v in cov.optical_angles(los_a))
    beta, alpha = (float(v) for v in mirror.inverse(ew, ns))
    rec = compare_frame(mirror, target_ew=ew, target_ns=ns, cmd_beta=beta, cmd_alpha=alpha,
                        enc_beta=beta + 1e-5, enc_alpha=alpha, sub_lon=sub, mounting=m)
    enc = mirror.forward(beta + 1e-5, alpha).los
    want = float(ground_error_km(los_a, np.asarray(enc)[None, :], sub, m)[0])
    assert abs(rec["enc_ground_km"] - want) < 1e-9 and rec["enc_ground_km"] > 0.1
    rec0 = compare_frame(mirror, target_ew=ew, target_ns=ns, cmd_beta=beta, cmd_alpha=alpha,
                         enc_beta=beta + 1e-5, enc_alpha=alpha, sub_lon=sub)
    assert abs(rec0["enc_ground_km"] - rec["enc_ground_km"]) > 1e-6
