"""The Modbus drive models' move speed (fakes/MODBUS.md clause 7), driven by pymodbus's own
client: the CS2RS runs PR0 at Pr9.03 rpm x Pr0.00 pulses/rev / 60, the TITAN a target move
at register pair 2's rpm, each re-targeting a moving axis at once; no resolution (CS2RS) or
0 rpm (TITAN) is refused."""
from __future__ import annotations

import pytest

import test_modbus_fake as base

plant, served = base.plant, base.served        # the fixtures of the fake's suite (TCP, RTU)
_w32, _s32 = base._w32, base._s32


def test_cs2rs_runs_pr0_at_its_rpm_at_pr000_pulses_per_revolution(served, plant):
    emu, c = served
    ax = plant.axes["ns"]
    hi, lo = c.read_holding_registers(0x0000, count=2, device_id=1).registers
    ppr = _s32(hi, lo)
    assert ppr == ax.config.steps_per_rev == 12_800           # commissioned for the bench
    c.write_register(0x000F, 1, device_id=1)
    c.write_registers(0x6200, [0x0001, *_w32(90_000), 75, 100, 100, 0, 0x10], device_id=1)
    plant.clock.sleep(0.3)
    assert ax.velocity == pytest.approx(75 * ppr / 60)          # 16 000 steps/s
    c.write_registers(0x6200, [0x0001, *_w32(95_000), 30, 100, 100, 0, 0x10], device_id=1)
    plant.clock.sleep(0.002)
    assert ax.moving and ax.velocity > 6_400                    # slowing down, not stopped
    plant.clock.sleep(0.3)
    assert ax.velocity == pytest.approx(30 * ppr / 60)          # 6 400 steps/s
    c.write_registers(0x0000, _w32(0), device_id=1)             # Pr0.00 = 0: no resolution
    rr = c.write_registers(0x6200, [0x0001, *_w32(0), 30, 100, 100, 0, 0x10], device_id=1)
    assert rr.isError() and rr.exception_code == 3
    assert ax.velocity == pytest.approx(30 * ppr / 60)


def test_titan_target_move_runs_at_the_rpm_of_pair_2(served, plant):
    emu, c = served
    ax = plant.axes["ew"]
    c.write_coil(7, False, device_id=2)
    c.write_coil(7, True, device_id=2)
    assert not c.write_registers(2, _w32(50), device_id=2).isError()
    assert c.read_holding_registers(2, count=2, device_id=2).registers == _w32(50)
    c.write_registers(0, _w32(80_000), device_id=2)
    c.write_coil(9, False, device_id=2)
    c.write_coil(9, True, device_id=2)
    plant.clock.sleep(0.3)
    assert ax.velocity == pytest.approx(50 * ax.config.steps_per_rev / 60)
    c.write_registers(2, _w32(0), device_id=2)
    c.write_coil(9, False, device_id=2)
    rr = c.write_coil(9, True, device_id=2)
    assert rr.isError() and rr.exception_code == 3


def test_a_speed_above_the_plants_top_speed_runs_at_it(served, plant):
    """The cap kept as a leniency (MODBUS.md): 600 rpm is 128 000 steps/s, the plant 40 000."""
    emu, c = served
    ax = plant.axes["ns"]
    c.write_register(0x000F, 1, device_id=1)
    c.write_registers(0x6200, [0x0001, *_w32(100_000), 600, 100, 100, 0, 0x10], device_id=1)
    plant.clock.sleep(0.5)
    assert ax.velocity == pytest.approx(ax.config.max_speed)
