"""The schema layer: every shipped scene, rig and profile validates against its declared model;
the models are strict for every file kind (no ``true`` for 1, no ``"3"`` for 3, no NaN or inf,
unknown keys refused with a did-you-mean); `bench schema KIND` prints a JSON Schema that
accepts the shipped files and refuses what the bench refuses; the tables the models keep
beside the drivers and the emulators say what those say."""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

from bench.cli import main
from bench.errors import InputError
from bench.scene.config import load_calibration, load_rig, load_scene
from drivers.errors import ConfigurationError
from drivers.files import load_toml
from drivers.modbus.profile import PROFILE_DIR, load_profile

ROOT = Path(__file__).resolve().parents[2]
SCENES = sorted((ROOT / "scenes").glob("*.toml"))
RIGS = sorted((ROOT / "rigs").glob("*.toml"))
PROFILES = sorted(PROFILE_DIR.glob("*.toml"))
ACCEPTANCE = sorted((ROOT / "acceptance").rglob("*.toml"))


def test_the_shipped_files_are_all_found():
    assert len(SCENES) == 7 and len(RIGS) == 4 and len(PROFILES) == 4
    assert ACCEPTANCE == []  # acceptance/ ships no TOML file; one would be added below


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.name)
def test_every_shipped_scene_validates(path):
    assert load_scene(path).name == path.stem


@pytest.mark.parametrize("path", RIGS, ids=lambda p: p.name)
def test_every_shipped_rig_validates_with_its_driver_params(path):
    rig = load_rig(path)
    assert rig.name and set(rig.axes) == set(rig.encoders) == {"ns", "ew"}


@pytest.mark.parametrize("path", PROFILES, ids=lambda p: p.name)
def test_every_shipped_profile_validates(path):
    assert load_profile(path).name == path.stem


# --------------------------------------------------------------------------- strictness

BASE_SCENE = """\
[region]
kind = "box"
ew_min_deg = -5.0
ew_max_deg = 5.0
ns_min_deg = -4.0
ns_max_deg = 4.0

[frame]
ew_deg = 2.0
ns_deg = 2.0

[scan]
repeats = 2
"""
CAL = """\
[mirror]
mode = "general"
outer_axis = [-0.7071067811865476, 0.7071067811865476, 0.0]
inner_axis = [0.0, 0.0, 1.0]
rest_normal = [0.7071067811865476, 0.7071067811865476, 0.0]
beta0_deg = 0.001

[calibration]
nominal_mode = "planar"
encoder_minus_commanded_urad = { ns = 1.0, ew = 2.0 }
run_id = 1
"""


def _write(tmp_path, text, name="f.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _scene_error(tmp_path, text) -> str:
    p = _write(tmp_path, text)
    with pytest.raises(InputError) as exc:
        load_scene(p)
    return str(exc.value).removeprefix(f"{p}:")


def _rig_error(tmp_path, text) -> str:
    p = _write(tmp_path, text, "r.toml")
    with pytest.raises(InputError) as exc:
        load_rig(p)
    return str(exc.value).removeprefix(f"{p}:")


def _cal_error(tmp_path, text) -> str:
    p = _write(tmp_path, text, "cal.toml")
    with pytest.raises(InputError) as exc:
        load_calibration(p)
    return str(exc.value).removeprefix(f"{p}:")


def _profile_error(tmp_path, text) -> str:
    p = _write(tmp_path, text, "prof.toml")
    with pytest.raises(ConfigurationError) as exc:
        load_profile(p)
    assert exc.value.device == str(p)
    return f"{exc.value.where}: {exc.value.message}"


@pytest.mark.parametrize("old,new,message", [
    ("repeats = 2", "repeats = true", "scan.repeats: must be an integer, got true (a boolean)"),
    ("repeats = 2", 'repeats = "3"', 'scan.repeats: must be an integer, got "3" (a string)'),
    ("repeats = 2", "repeats = 3.0", "scan.repeats: must be an integer, got 3.0"),
    ("ew_deg = 2.0", "ew_deg = true", "frame.ew_deg: must be a number, got true (a boolean)"),
    ("ew_deg = 2.0", "ew_deg = nan", "frame.ew_deg: must be a finite number, got nan"),
    ("ew_deg = 2.0", "ew_deg = inf", "frame.ew_deg: must be a finite number, got inf"),
    ("ew_deg = 2.0", "ew_deg = 1e-320", "frame.ew_deg: must not be a denormal number "
                                        "(0 < |x| < 2.23e-308), got 1e-320"),
    ("repeats = 2", "repeat = 2", "scan.repeat: unknown key; did you mean 'repeats'?"),
    ("ns_deg = 2.0", "ns_dg = 2.0", "frame.ns_dg: unknown key; did you mean 'ns_deg'?"),
    ('kind = "box"', 'kind = true', "region.kind: must be a string, got true (a boolean)"),
    ("[scan]", "[settle]\nkind = \"encoder\"\ncounts = 5\ntimeout_s = \"1\"\n[scan]",
     'settle.timeout_s: must be a number, got "1" (a string)'),
    ("[scan]", "[mirror]\nmode = \"general\"\nouter_axis = [1, 0, true]\n[scan]",
     "mirror.outer_axis: must be a number, got true (a boolean)"),
])
def test_scenes_are_strict(tmp_path, old, new, message):
    assert old in BASE_SCENE
    assert _scene_error(tmp_path, BASE_SCENE.replace(old, new, 1)) == message


SIM_CAN = (ROOT / "rigs" / "sim-can.toml").read_text()
SIM_SERIAL = (ROOT / "rigs" / "sim-serial.toml").read_text()
LAB = (ROOT / "rigs" / "example-lab.toml").read_text()


@pytest.mark.parametrize("text,old,new,message", [
    # the rig's own keys
    (SIM_CAN, "seed = 3", "seed = true", "seed: must be an integer, got true (a boolean)"),
    (SIM_CAN, "seed = 3", 'seed = "3"', 'seed: must be an integer, got "3" (a string)'),
    (SIM_CAN, "simulated = true", "simulated = 1", "simulated: must be true or false, got 1"),
    (SIM_CAN, "gear_ratio = 100", "gear_ratio = nan", "axes.ns.gear_ratio: must be a finite number, got nan"),
    (SIM_CAN, "gear_ratio = 100", "gear_ration = 100",
     "axes.ns.gear_ration: unknown key; did you mean 'gear_ratio'?"),
    # CANopen params: once int()-ed by the driver, so true and "3" were taken
    (SIM_CAN, "node_id = 1 }", "node_id = true }",
     "axes.ns.params.node_id: must be an integer, got true (a boolean)"),
    (SIM_CAN, "node_id = 1 }", 'node_id = "1" }',
     'axes.ns.params.node_id: must be an integer, got "1" (a string)'),
    (SIM_CAN, "node_id = 1 }", "node_id = 128 }", "axes.ns.params.node_id: must be in [1, 127], got 128"),
    (SIM_CAN, "node_id = 1 }", "node_id = 1, profile_velocity = 2.5 }",
     "axes.ns.params.profile_velocity: must be an integer, got 2.5"),
    (SIM_CAN, "node_id = 2 }", "node_id = 2, homing_method = 200 }",
     "axes.ew.params.homing_method: must be in [-128, 127], got 200"),
    (SIM_CAN, "node_id = 3 }", "node_id = 3, sdo_timeout = inf }",
     "encoders.ns.params.sdo_timeout: must be a finite number, got inf"),
    (SIM_CAN, "node_id = 3 }", "node_id = 3, state_timeout = 1.0 }",   # a drive's key only
     "encoders.ns.params.state_timeout: unknown key; did you mean 'sdo_timeout'?"),
    (SIM_CAN, "node_id = 4 }", 'node_id = 4, eds = "no/such.eds" }',
     "encoders.ew.params.eds: EDS file no/such.eds not found"),
    (SIM_CAN, "node_id = 4 }", 'node_id = 4, bitrate = "1M" }',
     'encoders.ew.params.bitrate: must be an integer, got "1M" (a string)'),
    # Zaber and ELCOMAT params
    (SIM_SERIAL, "device = 1, axis = 1", "device = 1, axis = true",
     "axes.ns.params.axis: must be an integer, got true (a boolean)"),
    (SIM_SERIAL, "device = 2, axis = 1", "device = 2, axis = 1, checksum = 1",
     "axes.ew.params.checksum: must be true or false, got 1"),
    (SIM_SERIAL, "device = 2, axis = 1", "device = 2, axis = 1, maxspeed = -5",
     "axes.ew.params.maxspeed: must be > 0, got -5"),
    (SIM_SERIAL, "device = 2, axis = 1", "device = 2, axis = 1, baudrat = 9600",
     "axes.ew.params.baudrat: unknown key; did you mean 'baudrate'?"),
    (SIM_SERIAL, "params = {}", "params = { sign_x = true }",
     "truth.params.sign_x: must be one of 1, -1, got true (a boolean)"),
    (SIM_SERIAL, "params = {}", "params = { scale_y = nan }",
     "truth.params.scale_y: must be a finite number, got nan"),
    # Modbus params and the profile each names
    (SIM_SERIAL, "unit = 3, baudrate = 115200", 'unit = 3, baudrate = "115200"',
     'encoders.ns.params.baudrate: must be an integer, got "115200" (a string)'),
    (SIM_SERIAL, "unit = 3, baudrate = 115200", "unit = 3, baudrate = 115200, channel = 1",
     "encoders.ns.params.channel: channel 1 not in 0..0 of profile briter_multiturn"),
    (LAB, "baudrate = 19200", "baudrate = 19200.0",
     "truth.params.baudrate: must be an integer, got 19200.0"),
    (LAB, 'port = "/dev/ttyS0"', 'port = 0', "truth.params.port: must be a string, got 0"),
])
def test_rigs_and_their_driver_params_are_strict(tmp_path, text, old, new, message):
    assert old in text
    assert _rig_error(tmp_path, text.replace(old, new, 1)) == message


PORT = "/dev/serial/by-id/usb-FTDI_USB-RS485_A10K3XYZ-if00-port0"


@pytest.mark.parametrize("text,old,new,message", [
    (LAB, 'baudrate = 115200, profile = "briter_multiturn", unit = 3',
     'baudrate = 9600, profile = "briter_multiturn", unit = 3',
     f"encoders.ns.params.baudrate: must equal axes.ns's (115200): devices on one port share "
     f"one link ({PORT})"),
    (LAB, 'port = "/dev/ttyS0"', f'port = "{PORT}"',
     f"truth.params.port: {PORT} is already axes.ns's port (Modbus): devices on one port share "
     f"one link, of one protocol"),
    (LAB, 'baudrate = 115200, profile = "briter_multiturn", unit = 3',
     'baudrate = 115200, profile = "briter_multiturn", unit = 3, latency_s = 0.016',
     f"encoders.ns.params.latency_s: must equal axes.ns's (None): devices on one port share "
     f"one link ({PORT})"),
    (LAB, 'profile = "leadshine_cs2rs", unit = 1', 'profile = "leadshine_cs2rs", unit = 1, trace = "a.trace"',
     None),     # one device names the line's trace file: the others share it
    (LAB.replace('unit = 1 }', 'unit = 1, trace = "a.trace" }'), 'unit = 2 }', 'unit = 2, trace = "b.trace" }',
     f"axes.ew.params.trace: must equal axes.ns's ('a.trace') or be left out: devices on one port "
     f"share one link and its trace ({PORT})"),
    (SIM_CAN, "params = { node_id = 2 }", "params = { node_id = 1 }",
     "axes.ew.params.node_id: node 1 is already axes.ns's: each device on a CAN bus has its own "
     "node id"),
    (SIM_CAN, "params = { node_id = 2 }", 'params = { node_id = 2, channel = "can0" }', None),
    (SIM_CAN.replace("node_id = 1 }", 'node_id = 1, channel = "can0" }'), "params = { node_id = 4 }",
     'params = { node_id = 4, channel = "can0", bitrate = 500000 }',
     "encoders.ew.params.bitrate: must equal axes.ns's (1000000): devices on one port share one "
     "link (socketcan:can0)"),
])
def test_devices_sharing_a_port_or_bus_must_agree_at_load(tmp_path, text, old, new, message):
    """What the drivers find only when the second device opens (ModbusLink.shared, ZaberLink,
    CanLink.shared, a node id twice on a bus) is found when the rig is loaded."""
    assert old in text
    if message is None:
        assert load_rig(_write(tmp_path, text.replace(old, new, 1), "r.toml")).axes
    else:
        assert _rig_error(tmp_path, text.replace(old, new, 1)) == message


@pytest.mark.parametrize("text,role,kind,can", [
    (SIM_CAN, "encoder.ns", "exception", "latency, no_answer, drop, garble, emcy, disconnect, stall"),
    (SIM_SERIAL, "axis.ns", "drop", "latency, no_answer, garble, bad_crc, exception, disconnect, stall"),
    (SIM_SERIAL, "truth", "bad_crc", "latency, no_answer, garble, exception, disconnect"),
    ((ROOT / "rigs" / "sim.toml").read_text(), "encoder.ew", "stall",
     "latency, no_answer, garble, exception, disconnect"),
    ((ROOT / "rigs" / "sim.toml").read_text(), "axis.ew", "bad_crc",   # Modbus TCP has no CRC
     "latency, no_answer, garble, exception, disconnect, stall"),
])
def test_a_fault_kind_the_devices_protocol_cannot_inject_is_refused_at_load(
        tmp_path, text, role, kind, can):
    rig = text + f'\n[faults]\n"{role}" = {{ {kind} = 0.1 }}\n'
    driver = load_rig(_write(tmp_path, text, "ok.toml"))
    drv = (driver.truth if role == "truth" else
           getattr(driver, "axes" if role.startswith("axis") else "encoders")[role[-2:]]).driver
    assert _rig_error(tmp_path, rig) == (f"faults.{role}.{kind}: the {drv} device's protocol "
                                         f"cannot inject {kind}; it can: {can}")


def test_a_rig_with_faults_for_a_truth_sensor_it_lacks_is_refused(tmp_path):
    text = (ROOT / "rigs" / "sim.toml").read_text().split("[truth]")[0]
    assert _rig_error(tmp_path, text + '[faults]\ntruth = { garble = 0.1 }\n') == \
        "faults.truth: this rig has no truth sensor to inject faults into"


def test_a_typo_in_a_driver_param_is_found_by_bench_plan_before_any_port_opens(
        tmp_path, capsys, monkeypatch):
    import bench.run.rig

    monkeypatch.setattr(bench.run.rig, "open_rig", lambda *a, **k: pytest.fail("rig opened"))
    rig = _write(tmp_path, LAB.replace("baudrate = 19200", "baudrat = 19200"), "lab.toml")
    assert main(["plan", str(ROOT / "scenes" / "point.toml"), "--rig", str(rig)]) == 2
    assert capsys.readouterr().err == (f"bench: {rig}:truth.params.baudrat: unknown key; "
                                       f"did you mean 'baudrate'?\n")


@pytest.mark.parametrize("old,new,message", [
    ("beta0_deg = 0.001", "beta0_deg = true", "mirror.beta0_deg: must be a number, got true (a boolean)"),
    ("beta0_deg = 0.001", "beta0_deg = nan", "mirror.beta0_deg: must be a finite number, got nan"),
    ("beta0_deg = 0.001", "beta0_dg = 0.001", "mirror.beta0_dg: unknown key; did you mean 'beta0_deg'?"),
    ("ns = 1.0", "ns = inf", "calibration.encoder_minus_commanded_urad.ns: must be a finite number, got inf"),
    ("ns = 1.0", 'ns = "1"', 'calibration.encoder_minus_commanded_urad.ns: must be a number, got "1" (a string)'),
    ('nominal_mode = "planar"', "nominal_mode = 1", "calibration.nominal_mode: must be a string, got 1"),
])
def test_calibration_files_are_strict(tmp_path, old, new, message):
    assert load_calibration(_write(tmp_path, CAL, "cal.toml")).provenance["run_id"] == 1
    assert old in CAL
    assert _cal_error(tmp_path, CAL.replace(old, new, 1)) == message


LEADSHINE = (PROFILE_DIR / "leadshine_cs2rs.toml").read_text()


@pytest.mark.parametrize("old,new,message", [
    ("slots = 10", "slots = true", "mapping.slots: must be an integer, got true (a boolean)"),
    ("slots = 10", 'slots = "10"', 'mapping.slots: must be an integer, got "10" (a string)'),
    ("scale = 1.0  ", "scale = nan  ", "registers.position.scale: must be a finite number, got nan"),
    ("scale = 1.0  ", "scale = inf  ", "registers.position.scale: must be a finite number, got inf"),
    ("max_read_gap = 4", "max_read_gapp = 4",
     "device.max_read_gapp: unknown key; did you mean 'max_read_gap'?"),
    ("homed = 6", "homed = 6.0", "status_bits.homed: must be an integer, got 6.0"),
])
def test_profiles_are_strict(tmp_path, old, new, message):
    assert old in LEADSHINE
    assert _profile_error(tmp_path, LEADSHINE.replace(old, new, 1)) == message


# --------------------------------------------------------------------------- the tables beside

def test_each_driver_takes_its_params_from_its_model():
    """Every driver's from_config checks its params with its registered model (the one
    place of types, bounds and defaults): a key only the model knows of is refused with the
    model's did-you-mean, whatever the driver; and the Modbus link's defaults are the model's."""
    from drivers.errors import ConfigurationError
    from drivers.modbus import link
    from drivers.params import MODBUS_BAUDRATE, MODBUS_RETRIES, MODBUS_TIMEOUT_S, PARAMS
    from drivers.registry import DRIVERS, driver_class

    assert set(PARAMS) == set(DRIVERS)
    required = {"modbus-drive": {"unit": 1, "profile": "leadshine_cs2rs"}, "cia402": {"node_id": 1},
                "modbus-encoder": {"unit": 1, "profile": "briter_multiturn"}, "cia406": {"node_id": 1}}
    for name in DRIVERS:
        with pytest.raises(ConfigurationError, match=r"^d \[latency\]: unknown key; did you mean "
                                                     r"'latency_s'\?$"):
            driver_class(name).from_config({**required.get(name, {}), "latency": 1.0}, name="d")
    assert (MODBUS_BAUDRATE, MODBUS_TIMEOUT_S, MODBUS_RETRIES) == (
        link.DEFAULT_BAUDRATE, link.DEFAULT_TIMEOUT, link.DEFAULT_RETRIES)


def test_the_fault_table_is_the_emulators_own():
    from bench.scene.rig_schema import DRIVER_PROTOCOLS, FAULT_KINDS, PROTOCOL_FAULTS, fault_kinds
    from fakes import canopen as fake_canopen
    from fakes import elcomat, faults, modbus_server, sim, zaber

    assert FAULT_KINDS == faults.KINDS
    assert PROTOCOL_FAULTS == {"modbus-tcp": modbus_server.TCP_FAULTS,
                               "modbus-rtu": modbus_server.RTU_FAULTS,
                               "zaber-ascii": zaber.FAULT_KINDS,
                               "canopen": fake_canopen.SDO_FAULTS,
                               "elcomat": elcomat.FAULT_KINDS}
    assert fake_canopen.SYNC_FAULTS == fake_canopen.SDO_FAULTS
    assert DRIVER_PROTOCOLS == sim.DRIVER_PROTOCOLS
    assert "stall" in fault_kinds("modbus-drive") and "stall" not in fault_kinds("modbus-encoder")


# --------------------------------------------------------------------------- JSON Schema

def _schema(capsys, kind) -> dict:
    assert main(["schema", kind]) == 0
    out = capsys.readouterr().out
    return json.loads(out)


_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}


def _errors(schema: dict, root: dict, v, where="") -> list[str]:
    """A JSON Schema validator for what `bench schema` emits ($ref, type, properties,
    required, additionalProperties, enum, const, bounds, items and their counts, pattern,
    oneOf, anyOf): no third-party package needed."""
    if "$ref" in schema:
        return _errors(root["$defs"][schema["$ref"].rsplit("/", 1)[1]], root, v, where)
    errs: list[str] = []
    if "oneOf" in schema or "anyOf" in schema:
        each = [_errors(s, root, v, where) for s in schema.get("oneOf", schema.get("anyOf"))]
        ok = [e for e in each if not e]
        if len(ok) != 1 if "oneOf" in schema else not ok:
            errs.append(f"{where}: {len(ok)} of the alternatives match")
            errs += min(each, key=len) if not ok else []  # the nearest alternative's errors
    t = schema.get("type")
    if t == "integer":
        good = isinstance(v, int) and not isinstance(v, bool)
    elif t == "number":
        good = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    else:
        good = t is None or isinstance(v, _TYPES[t])
    if not good:
        return errs + [f"{where}: not {t}"]
    if "enum" in schema and v not in schema["enum"] or "const" in schema and v != schema["const"]:
        errs.append(f"{where}: not one of the choices")
    for key, bad in (("minimum", lambda lo: v < lo), ("maximum", lambda hi: v > hi),
                     ("exclusiveMinimum", lambda lo: v <= lo), ("exclusiveMaximum", lambda hi: v >= hi)):
        if key in schema and bad(schema[key]):
            errs.append(f"{where}: {key}")
    if "pattern" in schema and isinstance(v, str) and not re.search(schema["pattern"], v):
        errs.append(f"{where}: pattern")
    if isinstance(v, list):
        if len(v) < schema.get("minItems", 0) or len(v) > schema.get("maxItems", len(v)):
            errs.append(f"{where}: item count")
        for i, x in enumerate(v):
            errs += _errors(schema.get("items", {}), root, x, f"{where}[{i}]")
    if isinstance(v, dict) and (t == "object" or "properties" in schema):
        props = schema.get("properties", {})
        errs += [f"{where}.{k}: required" for k in schema.get("required", []) if k not in v]
        for k, x in v.items():
            if k in props:
                errs += _errors(props[k], root, x, f"{where}.{k}")
            elif schema.get("additionalProperties") is False:
                errs.append(f"{where}.{k}: unknown")
            elif isinstance(schema.get("additionalProperties"), dict):
                errs += _errors(schema["additionalProperties"], root, x, f"{where}.{k}")
    return errs


@pytest.mark.parametrize("kind,paths", [("scene", SCENES), ("rig", RIGS), ("profile", PROFILES)])
def test_the_json_schema_accepts_the_shipped_files(capsys, kind, paths):
    schema = _schema(capsys, kind)
    assert schema["$schema"].startswith("https://json-schema.org/") and schema["type"] == "object"
    assert schema["additionalProperties"] is False
    for p in paths:
        assert _errors(schema, schema, load_toml(p)) == [], p


@pytest.mark.parametrize("kind,path,old,new,what", [
    ("scene", "scenes/point.toml", "repeats = 20", "repeats = true", ".scan.repeats: not integer"),
    ("scene", "scenes/point.toml", "repeats = 20", "repets = 20", ".scan.repets: unknown"),
    ("scene", "scenes/point.toml", "repeats = 20", "repeats = 0", ".scan.repeats: minimum"),
    ("rig", "rigs/sim-can.toml", "node_id = 1 }", 'node_id = "1" }', ".axes.ns.params.node_id: not integer"),
    ("rig", "rigs/sim-can.toml", "node_id = 1 }", "nodeid = 1 }", ".axes.ns.params.nodeid: unknown"),
    ("rig", "rigs/sim.toml", 'driver = "elcomat"', 'driver = "elcomatt"', ".truth: 0 of"),
    ("profile", "drivers/profiles/leadshine_cs2rs.toml", 'retry = "never"', 'retry = "no"',
     ".commands.home: 0 of"),
])
def test_the_json_schema_refuses_what_the_bench_refuses(capsys, kind, path, old, new, what):
    import tomllib

    schema = _schema(capsys, kind)
    text = (ROOT / path).read_text()
    assert old in text
    errs = _errors(schema, schema, tomllib.loads(text.replace(old, new, 1)))
    assert any(e.startswith(what) for e in errs), errs


def test_the_calibration_schema_accepts_a_calibration_file(capsys):
    import tomllib

    schema = _schema(capsys, "calibration")
    assert _errors(schema, schema, tomllib.loads(CAL)) == []
    assert _errors(schema, schema, tomllib.loads(CAL.replace('"general"', '"planar"')))
