"""pymodbus's own client walks each shipped profile's registers and commands against the
emulator (no driver code: the profile is only read as data), so a profile that disagrees
with the device document shows up here as an exception response or a wrong value."""
from __future__ import annotations

import pytest
from pymodbus.client import ModbusSerialClient, ModbusTcpClient

from drivers.modbus.profile import load_profile
from timebase.clock import SimClock
from fakes.modbus_server import ModbusEmulator
from fakes.plant import Plant, PlantConfig

DRIVES = {"leadshine_cs2rs": "leadshine-cs2rs", "arcus_titan": "arcus-titan"}


@pytest.fixture
def plant():
    p = Plant(PlantConfig(), clock=SimClock(), seed=9)
    yield p
    p.close()


def _client(address):
    if address.startswith("tcp://"):
        host, port = address[6:].rsplit(":", 1)
        return ModbusTcpClient(host, port=int(port), timeout=1.0, retries=0)
    return ModbusSerialClient(address, baudrate=115200, timeout=1.0, retries=0)


def _value(regs, signed, order):
    if len(regs) == 1:
        v, bits = regs[0], 16
    else:
        hi, lo = regs if order == "big" else regs[::-1]
        v, bits = (hi << 16) | lo, 32
    return v - (1 << bits) if signed and v >= 1 << (bits - 1) else v


def _run(c, prof, name, unit, target=0):
    for step in prof.commands[name]:
        if step.coil is not None:
            rr = c.write_coil(step.coil, step.value, device_id=unit)
        else:
            words = []
            for t in step.words:
                if t == "target":
                    raw = target & 0xFFFFFFFF
                    pair = [raw >> 16, raw & 0xFFFF]
                    words += pair if prof.word_order == "big" else pair[::-1]
                elif t == "speed":                  # a move without a speed: the default
                    words.append(prof.speed.default)
                elif isinstance(t, str):
                    words.append(prof.motion[t[7:]])
                else:
                    words.append(t)
            rr = (c.write_register(step.write, words[0], device_id=unit) if len(words) == 1
                  else c.write_registers(step.write, words, device_id=unit))
        assert not rr.isError(), f"{prof.name}: {name} step {step} -> {rr}"


def _read(c, prof, reg, unit):
    start = reg.address - reg.address % prof.read_alignment
    count = max(reg.words, prof.read_alignment)
    rr = c.read_holding_registers(start, count=count, device_id=unit)
    assert not rr.isError(), f"{prof.name}: read {reg} -> {rr}"
    off = reg.address - start
    return _value(rr.registers[off:off + reg.words], reg.signed, prof.word_order)


@pytest.mark.parametrize("transport", ["tcp", "rtu"])
@pytest.mark.parametrize("profile", sorted(DRIVES))
def test_drive_profile_against_the_fake(plant, profile, transport):
    prof = load_profile(profile)
    bits = prof.status_bits
    with ModbusEmulator(plant, {1: (DRIVES[profile], "ns")}, transport=transport) as emu:
        c = _client(emu.address)
        try:
            ax = plant.axes["ns"]
            _run(c, prof, "enable", 1)
            assert ax.enabled
            assert _read(c, prof, prof.registers["status"], 1) >> bits["enabled"] & 1
            _run(c, prof, "move_to", 1, target=-45_000)
            assert ax.target == -45_000
            assert _read(c, prof, prof.registers["status"], 1) >> bits["moving"] & 1
            plant.clock.sleep(3.0)
            assert _read(c, prof, prof.registers["position"], 1) == -45_000 == ax.position
            st = _read(c, prof, prof.registers["status"], 1)
            assert not st >> bits["moving"] & 1 and not st >> bits["fault"] & 1
            _run(c, prof, "home", 1)
            plant.clock.sleep(20.0)                  # final approach at the slow home speed
            assert _read(c, prof, prof.registers["status"], 1) >> bits["homed"] & 1
            assert _read(c, prof, prof.registers["position"], 1) == 0
            _run(c, prof, "move_to", 1, target=80_000)
            plant.clock.sleep(0.3)
            _run(c, prof, "stop", 1)
            plant.clock.sleep(0.5)
            assert not ax.moving and 0 < ax.position < 80_000
            ax.inject_stall()
            assert _read(c, prof, prof.registers["status"], 1) >> bits["fault"] & 1
            _run(c, prof, "clear_fault", 1)
            assert ax.fault is None
            _run(c, prof, "disable", 1)
            assert not ax.enabled
            if prof.mapping is not None:
                m = prof.mapping
                addrs = [0x602A, 0x602B, prof.registers["status"].address]
                assert not c.write_registers(m.config_address, addrs, device_id=1).isError()
                rr = c.read_holding_registers(m.read_address, count=3, device_id=1)
                assert _value(rr.registers[:2], True, "big") == ax.position
                rr = c.write_registers(m.config_address, [0x7777], device_id=1)
                assert rr.isError() and rr.exception_code == 3
        finally:
            c.close()


@pytest.mark.parametrize("profile,model,roles", [
    ("briter_multiturn", "briter-multiturn", "ns"),
    ("dual_encoder_interface", "dual-encoder", ("ns", "ew")),
])
def test_encoder_profile_against_the_fake(plant, profile, model, roles):
    prof = load_profile(profile)
    for role, target in (("ns", 30_000), ("ew", -20_000)):
        plant.axes[role].enable()
        plant.axes[role].move_to(target)
    plant.clock.sleep(3.0)
    with ModbusEmulator(plant, {2: (model, roles)}, transport="rtu") as emu:
        c = _client(emu.address)
        try:
            for ch in range(prof.channels):
                role = ("ns", "ew")[ch]
                got = _read(c, prof, prof.register("position", ch), 2)
                assert abs(got - plant.axes[role].encoder_counts()) <= 10
            if "set_zero" in prof.commands:
                _run(c, prof, "set_zero", 2)
                assert abs(_read(c, prof, prof.register("position", 0), 2)) <= 10
        finally:
            c.close()
