"""Scene and rig loading: every error names the file and the key, with an exact message."""
from __future__ import annotations

import math
from pathlib import Path

import pytest

from bench.scene.config import DEFAULT_RIG, load_rig, load_scene, rig_from_dict
from bench.errors import InputError

ROOT = Path(__file__).resolve().parents[2]

BASE = """\
[mirror]
mode = "planar"

[region]
kind = "box"
ew_min_deg = -5.0
ew_max_deg = 5.0
ns_min_deg = -4.0
ns_max_deg = 4.0

[frame]
ew_deg = 2.0
ns_deg = 2.0
overlap = 0.1
"""


def write(tmp_path, text, name="x.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def error_of(path) -> str:
    with pytest.raises(InputError) as exc:
        load_scene(path)
    return str(exc.value)


def test_minimal_scene_in_radians(tmp_path):
    sc = load_scene(write(tmp_path, BASE))
    assert sc.name == "x"
    assert sc.mirror_mode == "planar" and sc.mirror.name == "planar"
    assert sc.region.kind == "box"
    assert sc.region.ew_min == pytest.approx(math.radians(-5.0), abs=1e-15)
    assert sc.frame_ew == pytest.approx(math.radians(2.0), abs=1e-15)
    assert sc.overlap == 0.1 and sc.pattern == "serpentine" and sc.repeats == 1
    assert sc.settle.kind == "dwell" and sc.settle.dwell_s == 0.0
    assert sc.criteria.max_urad is None
    assert sc.lost_steps.threshold_counts == 400 and sc.lost_steps.action == "abort"
    assert sc.output_stem == "x" and sc.sub_lon is None and not sc.geostationary


@pytest.mark.parametrize("old,new,message", [
    # out of range
    ("overlap = 0.1", "overlap = 0.9", "x.toml:frame.overlap: must be in [0, 0.5), got 0.9"),
    ("overlap = 0.1", "overlap = -0.1", "x.toml:frame.overlap: must be in [0, 0.5), got -0.1"),
    ("ew_deg = 2.0", "ew_deg = 0.0", "x.toml:frame.ew_deg: must be in (0, 23], got 0"),
    # wrong type
    ("ew_deg = 2.0", 'ew_deg = "2"', 'x.toml:frame.ew_deg: must be a number, got "2" (a string)'),
    ("ew_deg = 2.0", "ew_deg = true", "x.toml:frame.ew_deg: must be a number, got true (a boolean)"),
    ("ew_deg = 2.0", "ew_deg = [2.0]", "x.toml:frame.ew_deg: must be a number, got an array"),
    ("[frame]", "[frame.ew_deg]", "x.toml:frame.ew_deg: must be a number, got a table"),
    # NaN and inf (TOML has both literals)
    ("ns_deg = 2.0", "ns_deg = nan", "x.toml:frame.ns_deg: must be a finite number, got nan"),
    ("ns_deg = 2.0", "ns_deg = inf", "x.toml:frame.ns_deg: must be a finite number, got inf"),
    ("ns_min_deg = -4.0", "ns_min_deg = -inf",
     "x.toml:region.ns_min_deg: must be a finite number, got -inf"),
    # missing
    ("ns_deg = 2.0\n", "", "x.toml:frame.ns_deg: required key is missing"),
    ('kind = "box"\n', "", "x.toml:region.kind: required key is missing"),
    # unknown keys, with a did-you-mean
    ("overlap = 0.1", "overlapp = 0.1",
     "x.toml:frame.overlapp: unknown key; did you mean 'overlap'?"),
    ('mode = "planar"', 'mode = "planar"\nmodes = 1',
     "x.toml:mirror.modes: unknown key; did you mean 'mode'?"),
    # choices
    ('mode = "planar"', 'mode = "planr"',
     "x.toml:mirror.mode: must be one of 'planar', 'y45', 'x45', 'general', got 'planr'; "
     "did you mean 'planar'?"),
    ('kind = "box"', 'kind = "disk"',
     "x.toml:region.kind: must be one of 'box', 'full_disk', 'sector', 'point', 'grid', got "
     "'disk'; did you mean 'full_disk'?"),
    # relations between keys
    ("ew_max_deg = 5.0", "ew_max_deg = -6.0",
     "x.toml:region.ew_max_deg: must be > ew_min_deg (-5), got -6"),
])
def test_scene_errors_name_file_and_key(tmp_path, old, new, message):
    assert old in BASE
    p = write(tmp_path, BASE.replace(old, new, 1))
    assert error_of(p) == message.replace("x.toml", str(p))


@pytest.mark.parametrize("extra,message", [
    ("[scan]\nrepeats = 1.5\n", "scan.repeats: must be an integer, got 1.5"),
    ("[scan]\nrepeats = 0\n", "scan.repeats: must be in [1, 100000], got 0"),
    ('[scan]\npattern = "zigzag"\n',
     "scan.pattern: must be one of 'serpentine', 'sweep', got 'zigzag'"),
    ("[scan]\nspace_looks_deg = [[1.0]]\n",
     "scan.space_looks_deg[0]: must be an array of two numbers, got an array"),
    ("[scan]\nspace_looks_deg = [[1.0, nan]]\n",
     "scan.space_looks_deg[0]: must be a finite number, got nan"),
    ('[settle]\nkind = "encoder"\ntimeout_s = 1.0\n', "settle.counts: required key is missing"),
    ('[settle]\nkind = "encoder"\ncounts = 5\ntimeout_s = 1.0\ndwell_s = 2.0\n',
     "settle.dwell_s: must be <= timeout_s (1), got 2"),
    ("[settle]\ndwell_s = -1\n", "settle.dwell_s: must be in [0, 60], got -1"),
    # counts belongs to the encoder rule only
    ('[settle]\ncounts = 3\n', "settle.counts: unknown key; known keys: dwell_s, kind"),
    ("[criteria]\nmax_urad = 0\n", "criteria.max_urad: must be in (0, 3.14159e+06], got 0"),
    ("[criteria]\nrms_urd = 5\n", "criteria.rms_urd: unknown key; did you mean 'rms_urad'?"),
    ('[lost_steps]\naction = "retry"\n',
     "lost_steps.action: must be one of 'abort', 'rehome', got 'retry'"),
    ("nmae = 'x'\n", "nmae: unknown key; did you mean 'name'?"),
])
def test_more_scene_errors(tmp_path, extra, message):
    top_level = not extra.startswith("[")
    text = extra + BASE if top_level else BASE + extra
    p = write(tmp_path, text)
    assert error_of(p) == f"{p}:{message}"


@pytest.mark.parametrize("stem", ["../evil", "/etc/passwd", "a/b", ".hidden", "a..b", ""])
def test_output_stem_cannot_escape_the_output_folder(tmp_path, stem):
    p = write(tmp_path, BASE + f'[output]\nstem = "{stem}"\n')
    assert error_of(p) == (f"{p}:output.stem: must be a plain file stem (letters, digits, '_', "
                           f"'-', '.'; no folders), got '{stem}'")


def test_scene_name_cannot_smuggle_a_path_into_the_default_stem(tmp_path):
    p = write(tmp_path, 'name = "../up"\n' + BASE)
    assert error_of(p) == (f"{p}:output: must be a plain file stem (letters, digits, '_', '-', "
                           f"'.'; no folders), got '../up'")


def test_toml_syntax_error_gives_file_and_line(tmp_path):
    p = write(tmp_path, BASE.replace("overlap = 0.1", "overlap = = 0.1"))
    msg = error_of(p)
    assert msg.startswith(f"{p}:14: TOML syntax error: ")
    assert "column 11" in msg and "\n" not in msg


def test_missing_file(tmp_path):
    assert error_of(tmp_path / "nope.toml") == f"{tmp_path / 'nope.toml'}: no such file"


def test_absurd_grid_is_refused_before_planning(tmp_path):
    text = BASE.replace("ew_deg = 2.0", "ew_deg = 0.01").replace("ns_deg = 2.0", "ns_deg = 0.01")
    p = write(tmp_path, text)
    # (10 - 0.01)/0.009 = 1110 -> 1111 columns, (8 - 0.01)/0.009 = 887.8 -> 889 rows
    assert error_of(p) == (f"{p}:frame: plan would have about 987679 frames (987679 x 1 repeats), "
                           f"more than the limit of 100000; use larger frames, a smaller region, fewer "
                           f"repeats or space looks")


def test_repeats_count_towards_the_frame_limit(tmp_path):
    p = write(tmp_path, BASE + "[scan]\nrepeats = 10000\n")
    # (10 - 2)/1.8 = 4.4 -> 6 columns, (8 - 2)/1.8 = 3.3 -> 5 rows: 30 frames x 10000
    assert error_of(p) == (f"{p}:frame: plan would have about 300000 frames (30 x 10000 repeats), "
                           f"more than the limit of 100000; use larger frames, a smaller region, fewer "
                           f"repeats or space looks")


def test_space_looks_count_towards_the_frame_limit(tmp_path):
    """100 space looks x 1 000 repeats is 100 000 frames more than the region's: counted before
    anything is planned (was: only the region's frames x repeats were counted)."""
    looks = ", ".join(["[-10.0, 0.0]"] * 100)
    p = write(tmp_path, BASE + f"[scan]\nrepeats = 1000\nspace_looks_deg = [{looks}]\n")
    assert error_of(p) == (f"{p}:frame: plan would have about 130000 frames ((30 + 100 space "
                           f"looks) x 1000 repeats), more than the limit of 100000; use larger "
                           f"frames, a smaller region, fewer repeats or space looks")


def test_geostationary_regions_need_a_sub_longitude(tmp_path):
    p = write(tmp_path, BASE.replace('kind = "box"', 'kind = "full_disk"'))
    assert error_of(p) == f"{p}:region.sub_lon_deg: required key is missing"


def test_general_gimbal(tmp_path):
    text = BASE.replace('mode = "planar"', 'mode = "general"\nouter_axis = [-1, 1, 0.001]\n'
                        'inner_axis = [0, 0, 1]\nrest_normal = [1, 1, 0]\nbeta0_deg = 0.01')
    sc = load_scene(write(tmp_path, text))
    assert sc.mirror_mode == "general"
    assert sc.mirror.beta0 == pytest.approx(math.radians(0.01), abs=1e-15)
    bad = BASE.replace('mode = "planar"', 'mode = "general"\nouter_axis = [0, 0, 1]\n'
                       'inner_axis = [0, 0, 2]\nrest_normal = [1, 1, 0]')
    p = write(tmp_path, bad, "bad.toml")
    assert error_of(p) == (f"{p}:mirror: not a valid gimbal: outer and inner axes are parallel: "
                           f"the gimbal has one axis only")


@pytest.mark.parametrize("name,kind,repeats", [
    ("full_disk", "full_disk", 1), ("sector", "sector", 1), ("point", "point", 20),
    ("calibration_grid", "grid", 2), ("full_disk_positive", "full_disk", 1),
    ("calibration_grid_positive", "grid", 2), ("sector_sweep", "sector", 1)])
def test_shipped_scenes_load(name, kind, repeats):
    sc = load_scene(ROOT / "scenes" / f"{name}.toml")
    assert sc.name == name and sc.region.kind == kind and sc.repeats == repeats
    assert sc.approach == ("positive" if name.endswith("_positive") else "direct")


def test_every_shipped_scene_is_in_the_list_above():
    shipped = {p.stem for p in (ROOT / "scenes").glob("*.toml")}
    assert shipped == {"full_disk", "sector", "point", "calibration_grid", "full_disk_positive",
                       "calibration_grid_positive", "sector_sweep"}


def test_full_disk_scene_numbers():
    sc = load_scene(ROOT / "scenes" / "full_disk.toml")
    assert math.degrees(sc.sub_lon) == pytest.approx(104.7, abs=1e-12)
    assert math.degrees(sc.frame_ew) == pytest.approx(2.0, abs=1e-12)
    assert [tuple(round(math.degrees(v), 9) for v in p) for p in sc.space_looks] == \
        [(-10.5, 0.0), (10.5, 0.0)]
    assert sc.criteria.max_urad == 200.0 and sc.criteria.p9973_urad == 180.0


# ----------------------------------------------------------------------------- rigs

def test_default_rig_is_the_shipped_sim_rig():
    built_in = load_rig(None)
    shipped = load_rig(ROOT / "rigs" / "sim.toml")
    assert built_in.simulated and built_in.clock == "sim"
    for f in ("name", "simulated", "seed", "clock", "axes", "encoders", "truth", "faults", "bus",
              "sim_mirror", "frame_overhead_s", "settle_estimate_s"):
        assert getattr(built_in, f) == getattr(shipped, f), f


def test_the_default_rig_is_defined_once():
    """One default rig: the packaged file load_rig(None) reads. rigs/sim.toml is a link to it
    (committed as a symlink), no other TOML file of the tree holds the same rig, and no module
    of bench, drivers or fakes defines a default rig or device list of its own."""
    import ast
    import subprocess
    import tomllib

    from bench.scene.config import DEFAULT_RIG_FILE

    assert DEFAULT_RIG_FILE.parent == ROOT / "bench" / "scene" and DEFAULT_RIG_FILE.is_file()
    assert DEFAULT_RIG == tomllib.loads(DEFAULT_RIG_FILE.read_text(encoding="utf-8"))
    link = ROOT / "rigs" / "sim.toml"
    assert link.is_symlink() and link.resolve() == DEFAULT_RIG_FILE.resolve()
    tracked = subprocess.run(["git", "ls-files", "-s", "rigs/sim.toml"], cwd=ROOT,
                             capture_output=True, text=True).stdout
    if tracked:  # in a git checkout: committed as a link (mode 120000), not as a copy
        assert tracked.startswith("120000 "), tracked
    same = []
    for f in ROOT.rglob("*.toml"):
        if ".venv" in f.parts or f.resolve() == DEFAULT_RIG_FILE.resolve():
            continue
        try:
            data = tomllib.loads(f.read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError):
            continue
        if data == DEFAULT_RIG or (data.get("axes") == DEFAULT_RIG["axes"]
                                   and data.get("encoders") == DEFAULT_RIG["encoders"]):
            same.append(str(f.relative_to(ROOT)))
    assert same == []
    defined = []
    for top in ("bench", "drivers", "fakes"):
        for py in (ROOT / top).rglob("*.py"):
            for node in ast.walk(ast.parse(py.read_text(encoding="utf-8"))):
                targets = (node.targets if isinstance(node, ast.Assign) else
                           [node.target] if isinstance(node, ast.AnnAssign) else [])
                defined += [f"{py.relative_to(ROOT)}:{t.id}" for t in targets
                            if isinstance(t, ast.Name) and t.id.startswith(("DEFAULT_RIG", "DEFAULT_DEVICES"))]
    assert sorted(defined) == ["bench/scene/config.py:DEFAULT_RIG", "bench/scene/config.py:DEFAULT_RIG_FILE",
                               "bench/scene/config.py:DEFAULT_RIG_NAME"]


def test_the_roles_are_defined_once():
    """The axis and device role names are spelt out in bench.model.roles alone (the bench's
    configuration, engine and rig, and the fakes, import them from there)."""
    import ast

    from bench.model.roles import AXIS_ROLES, DEVICE_ROLES

    assert AXIS_ROLES == ("ns", "ew")
    assert DEVICE_ROLES == ("axis.ns", "axis.ew", "encoder.ns", "encoder.ew", "truth")
    spelt = []
    for top in ("bench", "drivers", "fakes"):
        for py in (ROOT / top).rglob("*.py"):
            for node in ast.walk(ast.parse(py.read_text(encoding="utf-8"))):
                if not isinstance(node, (ast.Assign, ast.AnnAssign)) or node.value is None:
                    continue
                targets = node.targets if isinstance(node, ast.Assign) else [node.target]
                names = [t.id for t in targets if isinstance(t, ast.Name)]
                if any(n.endswith("ROLES") for n in names):
                    spelt.append(f"{py.relative_to(ROOT)}:{names[0]}")
    assert sorted(spelt) == ["bench/model/roles.py:AXIS_ROLES", "bench/model/roles.py:DEVICE_ROLES"]


def test_rig_derived_scales():
    rig = load_rig(None)
    ax = rig.axes["ns"]
    assert ax.steps_per_rad == pytest.approx(12800 * 100 / (2 * math.pi), rel=1e-15)
    assert ax.soft_limits == pytest.approx((math.radians(-15), math.radians(15)), abs=1e-15)
    assert ax.to_steps(math.radians(5.25)) == 18667
    assert float(ax.to_angle(18667)) == pytest.approx(math.radians(5.25), abs=0.5 / ax.steps_per_rad)
    enc = rig.encoders["ew"]
    assert enc.counts_per_rad == pytest.approx(2 ** 24 / (2 * math.pi), rel=1e-15)
    assert enc.to_counts(0.01) == round(0.01 * 2 ** 24 / (2 * math.pi))
    assert rig.truth.driver == "elcomat"


@pytest.mark.parametrize("name,axis_driver,enc_driver,bus", [
    ("sim-serial", "zaber-ascii", "modbus-encoder", "rtu"),
    ("sim-can", "cia402", "cia406", "tcp"),
    ("example-lab", "modbus-drive", "modbus-encoder", "tcp")])
def test_shipped_rigs_load(name, axis_driver, enc_driver, bus):
    rig = load_rig(ROOT / "rigs" / f"{name}.toml")
    assert rig.axes["ew"].driver == axis_driver and rig.encoders["ns"].driver == enc_driver
    assert rig.bus == bus
    assert rig.simulated == (name != "example-lab")


def _rig(**changes):
    import copy

    d = copy.deepcopy(DEFAULT_RIG)
    for dotted, value in changes.items():
        keys = dotted.split("__")
        t = d
        for k in keys[:-1]:
            t = t[k]
        if value is None:
            del t[keys[-1]]
        else:
            t[keys[-1]] = value
    return d


@pytest.mark.parametrize("changes,message", [
    ({"axes__ns__driver": "zaber"},
     "r.toml:axes.ns.driver: must be one of 'cia402', 'modbus-drive', 'zaber-ascii', got 'zaber'; "
     "did you mean 'zaber-ascii'?"),
    ({"axes__ns__driver": "cia406"},
     "r.toml:axes.ns.driver: must be one of 'cia402', 'modbus-drive', 'zaber-ascii', got 'cia406'; "
     "did you mean 'cia402'?"),
    ({"axes__ew__soft_limits_deg": [5.0, -5.0]},
     "r.toml:axes.ew.soft_limits_deg: must be [low, high] with low < high, got [5, -5]"),
    ({"axes__ew__soft_limits_deg": [float("nan"), 5.0]},
     "r.toml:axes.ew.soft_limits_deg: must be a finite number, got nan"),
    ({"axes__ew__gear_ratio": -1},
     "r.toml:axes.ew.gear_ratio: must be in (0, 1e+06], got -1"),
    ({"axes__ew__max_speed_steps_s": float("inf")},
     "r.toml:axes.ew.max_speed_steps_s: must be a finite number, got inf"),
    ({"axes__ew__steps_per_rev": None}, "r.toml:axes.ew.steps_per_rev: required key is missing"),
    ({"axes__ew__home": 0.0}, "r.toml:axes.ew.home: unknown key; did you mean 'home_deg'?"),
    ({"encoders__ns__counts_per_rad": 1000.0},
     "r.toml:encoders.ns.counts_per_rad: give counts_per_rad or counts_per_rev, not both"),
    ({"encoders__ew": None}, "r.toml:encoders.ew: required key is missing"),
    ({"simulated": False, "clock": "real"},
     "r.toml:bus: only a simulated rig chooses its bus; a real rig's drivers name their ports"),
    ({"seed": -1}, "r.toml:seed: must be in [0, 9.22337e+18], got -1"),
    ({"clock": "wall"}, "r.toml:clock: must be one of 'sim', 'real', got 'wall'"),
    ({"faults": {"axis.ns": {"no_answr": 0.1}}},
     "r.toml:faults.axis.ns.no_answr: unknown fault kind; did you mean 'no_answer'?"),
    ({"faults": {"axis.ns": {"garble": 1.5}}},
     "r.toml:faults.axis.ns.garble: must be in [0, 1], got 1.5"),
    ({"faults": {"encoder.nss": {"garble": 0.1}}},
     "r.toml:faults.encoder.nss: unknown key; did you mean 'encoder.ns'?"),
    ({"simulated": False, "bus": None, "faults": {"encoder.ns": {"garble": 0.1}}},
     "r.toml:faults: fault injection needs a simulated rig (simulated = true)"),
])
def test_rig_errors(changes, message):
    with pytest.raises(InputError) as exc:
        rig_from_dict(_rig(**changes), "r.toml")
    assert str(exc.value) == message


@pytest.mark.parametrize("changes,message", [
    ({"axes__ns__home_deg": 20.0},
     "r.toml:axes.ns.home_deg: must be within soft_limits_deg [-15, 15], got 20"),
    ({"axes__ew__steps_per_rev": 1e9, "axes__ew__gear_ratio": 1000},
     "r.toml:axes.ew.steps_per_rev: 1e+09 steps/rev x gear 1000 puts the soft limits [-15, 15] "
     "deg 4.167e+10 steps from home, beyond the drives' signed 32-bit position (2147483647); "
     "use fewer microsteps or narrower limits"),
    ({"encoders__ns__counts_per_rev": 1e11},
     "r.toml:encoders.ns.counts_per_rev: counts_per_rev = 1e+11 gives counts up to 4.167e+09 "
     "over axes.ns.soft_limits_deg [-15, 15], beyond the encoder's signed 32-bit count "
     "(2147483647)"),
    ({"encoders__ew__zero_counts": 2**24},
     "r.toml:encoders.ew.zero_counts: must be within the encoder's range (one revolution "
     "signed about zero), [-8388608, 8388608] counts, got 16777216"),
    ({"simulated": False, "clock": "real", "bus": None, "encoders__ew__zero_counts": 2**31 + 1},
     "r.toml:encoders.ew.zero_counts: must be within the encoder's range (signed 32 bits), "
     "[-2147483648, 2147483648] counts, got 2147483649"),
    ({"encoders__ew__zero_counts": -8_000_000},
     "r.toml:encoders.ew.zero_counts: -8000000 puts the soft limit -15 deg at -8699051 counts, "
     "beyond the encoder's range [-8388608, 8388608]: the reading would wrap there"),
    ({"encoders__ns__counts_per_rev": 4000},
     "r.toml:encoders.ns.counts_per_rev: counts_per_rev = 4000 makes one lost stepper cycle "
     "(4 full steps, 1/50 motor rev at gear 100) 0.8 counts, not more than one count: "
     "lost-step detection could never see it"),
])
def test_physically_impossible_rigs_are_refused_at_load(changes, message):
    with pytest.raises(InputError) as exc:
        rig_from_dict(_rig(**changes), "r.toml")
    assert str(exc.value) == message


def test_rig_faults_from_dotted_toml_tables(tmp_path):
    text = (ROOT / "rigs" / "sim.toml").read_text() + (
        "\n[faults.axis.ns]\nno_answer = 0.01\n[faults]\n\"encoder.ew\" = { garble = 0.02 }\n")
    rig = load_rig(write(tmp_path, text, "r.toml"))
    assert rig.faults == {"axis.ns": {"no_answer": 0.01}, "encoder.ew": {"garble": 0.02}}


def test_rig_faults_are_kept_per_role():
    rig = rig_from_dict(_rig(faults={"encoder.ns": {"garble": 0.01, "no_answer": 0.002}}), "r.toml")
    assert rig.faults == {"encoder.ns": {"garble": 0.01, "no_answer": 0.002}}


def test_a_lost_step_threshold_of_a_stepper_cycle_or_more_is_refused_before_planning(
        tmp_path, monkeypatch):
    """The engine calls steps lost at |encoder - commanded| > threshold_counts; a stepper slips
    by whole cycles (4 full steps: 2**24 / (50 x 100) = 3355.4 counts on the default rig).
    A threshold below one cycle is taken; at or above it, refused naming the scene's key
    before a single frame is planned."""
    import dataclasses

    from bench.scene import planner
    from bench.scene.config import check_lost_step_threshold, step_cycle_counts

    rig = load_rig(None)
    assert step_cycle_counts(rig.axes["ns"], rig.encoders["ns"]) == pytest.approx(2**24 / 5000)
    scene = load_scene(ROOT / "scenes" / "point.toml")
    check_lost_step_threshold(dataclasses.replace(
        scene, lost_steps=dataclasses.replace(scene.lost_steps, threshold_counts=3355)), rig)
    bad = dataclasses.replace(scene, lost_steps=dataclasses.replace(scene.lost_steps,
                                                                    threshold_counts=3356))
    monkeypatch.setattr(planner, "region_geometry", lambda *a: pytest.fail("planned"))
    with pytest.raises(InputError) as exc:
        planner.make_plan(bad, rig)
    assert str(exc.value) == (
        f"{scene.path}:lost_steps.threshold_counts: must be below one lost stepper cycle on the "
        f"ns axis of rig <default simulated rig> (3355 counts: 4 full steps at gear 100, encoder "
        f"1.67772e+07 counts/rev), got 3356: steps lost would pass unseen")


def test_a_real_multiturn_encoder_may_have_its_zero_beyond_one_revolution():
    """Multi-turn encoders (BRITER, CiA 406) count over 32 bits: a zero three revolutions in
    is a real rig's calibration; only the simulated encoder wraps at one revolution."""
    rig = rig_from_dict(_rig(simulated=False, clock="real", bus=None,
                             encoders__ns__zero_counts=3 * 2**24), "r.toml")
    assert rig.encoders["ns"].zero_counts == 3 * 2**24
    with pytest.raises(InputError, match="one revolution signed about zero"):
        rig_from_dict(_rig(encoders__ns__zero_counts=3 * 2**24), "r.toml")
