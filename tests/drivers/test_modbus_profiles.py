"""Profile loading and validation: every shipped profile loads; every bad key is named with
its file; read planning follows each device's limits."""
from __future__ import annotations

import re

import pytest

from drivers.errors import ConfigurationError
from drivers.modbus import load_profile, plan_reads, shipped
from drivers.modbus.devices import decode, encode32
from drivers.modbus.profile import PROFILE_DIR, Register

LEADSHINE = (PROFILE_DIR / "leadshine_cs2rs.toml").read_text()


def test_shipped_profiles_load_with_their_facts():
    assert shipped() == ["arcus_titan", "briter_multiturn", "dual_encoder_interface",
                         "leadshine_cs2rs"]
    ls = load_profile("leadshine_cs2rs")
    assert ls.kind == "drive" and ls.word_order == "big"
    assert ls.registers["position"].address == 0x602A and ls.registers["position"].words == 2
    assert ls.status_bits == {"fault": 0, "enabled": 1, "moving": 2, "in_position": 4, "homed": 6}
    (move,) = ls.commands["move_to"]
    assert move.write == 0x6200 and move.retry == "verify" and move.words[-1] == 0x10
    assert ls.commands["home"][0].retry == "never"
    assert ls.mapping.config_address == 0x0F10 and ls.mapping.read_address == 0x0F00
    ti = load_profile("arcus_titan")
    assert (ti.max_read_registers, ti.read_alignment) == (2, 2)
    assert [(s.coil, s.value, s.retry) for s in ti.commands["move_to"][1:]] == [
        (9, False, "safe"), (9, True, "verify")]
    enc = load_profile("briter_multiturn")
    assert enc.kind == "encoder" and enc.registers["position"].signed
    dual = load_profile("dual_encoder_interface")
    assert dual.channels == 2 and dual.register("position", 1).address == 2


def _sub(text, old, new):
    """Replace the first occurrence of ``old`` at a line start (not in a comment), else anywhere."""
    out, n = re.subn("(?m)^" + re.escape(old), lambda m: new, text, count=1)
    return out if n else text.replace(old, new, 1)


def _bad(tmp_path, text, name="lab_drive.toml"):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(ConfigurationError) as info:
        load_profile(p)
    assert info.value.device == str(p)
    return info.value


@pytest.mark.parametrize("old,new,key,msg", [
    ('word_order = "big"', 'word_order = "middle"', "device.word_order",
     "must be one of 'big', 'little', got 'middle'"),
    ("[registers.status]", "[registers.statuz]", "registers.statuz",
     "unknown key; did you mean 'status'?"),
    ("address = 0x602A", "address = 0x1602A", "registers.position.address", "must be in [0, 65535]"),
    ('type = "int32"', 'type = "int24"', "registers.position.type", "must be one of"),
    ("moving = 2", "movin = 2", "status_bits.movin", "unknown key; did you mean 'moving'?"),
    ("homed = 6", "homed = 16", "status_bits.homed", "must be in [0, 15]"),
    ('"motion.accel"', '"motion.accl"', "commands.move_to[0].words[3]", "no key 'accl'"),
    ('unit = "rpm"', 'unit = "rps"', "speed.unit", "must be one of 'rpm', 'steps/s'"),
    ("pulses_per_rev = 12800", "", "speed.pulses_per_rev", 'required when unit is "rpm"'),
    ("max = 600", "max = 70000", "speed.max", "must be <= 65535"),
    ("default = 600", "default = 601", "speed.default", "above max 600"),
    ("[speed]", "[sped]", "sped", "unknown key; did you mean 'speed'?"),
    ('"target"', '"targt"', "commands.move_to[0].words[1]", "unknown token"),
    ('retry = "never"', 'retry = "sometimes"', "commands.home[0].retry",
     "must be one of 'safe', 'verify', 'never', got 'sometimes'"),
    ("stop = { write = 0x6002, words = [0x0040] }", "", "commands.stop",
     "required key is missing (a drive profile needs this command)"),
    ("slots = 10", "slots = 0", "mapping.slots", "must be in [1, 125]"),
    ("scale = 1.0", "scale = 0", "registers.position.scale", "non-zero"),
    ("scale = 1.0", "scale = nan", "registers.position.scale", "finite"),
    ("scale = 1.0", "scale = -inf", "registers.position.scale", "finite"),
])
def test_each_bad_key_is_named(tmp_path, old, new, key, msg):
    assert old in LEADSHINE
    err = _bad(tmp_path, _sub(LEADSHINE, old, new))
    assert err.where == key
    assert msg in err.message
    assert str(err).startswith(f"{tmp_path / 'lab_drive.toml'} [{key}]: ")


def test_structural_errors(tmp_path):
    assert _bad(tmp_path, "x = 1\n" + LEADSHINE).where == "x"
    assert _bad(tmp_path, "x = 1").where == "device"   # missing comes first ...
    err = _bad(tmp_path, LEADSHINE.replace("[device]", "[devise]"))
    assert (err.where, err.message) == ("devise", "unknown key; did you mean 'device'?")  # ... but a near miss
    assert _bad(tmp_path, "[device]\nname='a'\nkind='drive'\nmodel='m'\n").where == "device.manual"
    assert "TOML syntax error" in _bad(tmp_path, "[device\n").message
    err = _bad(tmp_path, LEADSHINE.replace("enable = { write = 0x000F, words = [1] }",
                                           "enable = { write = 0x000F, coil = 3 }"))
    assert err.where == "commands.enable[0]" and "exactly one of" in err.message
    titan = (PROFILE_DIR / "arcus_titan.toml").read_text()
    err = _bad(tmp_path, _sub(titan, "address = 10", "address = 11"))
    assert err.where == "registers.status.address" and "must be even" in err.message
    with pytest.raises(ConfigurationError, match="no such profile; shipped: arcus_titan"):
        load_profile("no_such_drive")


def test_a_lab_profile_by_path(tmp_path):
    p = tmp_path / "lab.toml"
    p.write_text(LEADSHINE.replace('name = "leadshine_cs2rs"', 'name = "lab"'))
    assert load_profile(str(p)).name == "lab"


def test_read_plans_respect_each_device():
    ls = load_profile("leadshine_cs2rs")
    regs = [ls.registers["position"], ls.registers["status"]]
    assert [(s.start, s.count) for s in plan_reads(regs, ls)] == [(0x1003, 1), (0x602A, 2)]
    ti = load_profile("arcus_titan")
    regs = [ti.registers["position"], ti.registers["status"]]
    assert [(s.start, s.count) for s in plan_reads(regs, ti)] == [(0, 2), (10, 2)]
    dual = load_profile("dual_encoder_interface")
    regs = [dual.register("position", 1), dual.register("position", 0)]
    assert [(s.start, s.count) for s in plan_reads(regs, dual)] == [(0, 4)]


def test_word_orders_and_signs():
    r32 = Register("p", 0, "int32")
    assert decode(r32, [0xFFFF, 0xFFFE], "big") == -2
    assert decode(r32, [0xFFFE, 0xFFFF], "little") == -2
    assert decode(Register("p", 0, "uint32"), [0xFFFF, 0xFFFE], "big") == 0xFFFFFFFE
    assert decode(Register("s", 0, "int16"), [0x8000], "big") == -32768
    assert encode32(-70_000, "big") == [0xFFFE, 0xEE90]
    assert encode32(-70_000, "little") == [0xEE90, 0xFFFE]


def test_alarm_register_and_codes(tmp_path):
    text = LEADSHINE.replace("[status_bits]", '[registers.alarm]\naddress = 0x2203\n\n'
                             '[alarms]\n"0x0006" = "stall"\n\n[status_bits]', 1)
    p = tmp_path / "with_alarm.toml"
    p.write_text(text)
    prof = load_profile(p)
    assert prof.registers["alarm"].address == 0x2203 and prof.alarms == {6: "stall"}
    err = _bad(tmp_path, text.replace('"0x0006" = "stall"', '"six" = "stall"'))
    assert err.where == "alarms.six" and "integer code" in err.message
