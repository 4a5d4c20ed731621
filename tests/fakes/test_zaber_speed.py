"""The Zaber fake's moves at a set speed (clause C6, ``move abs|rel N V [A]``, the form
zaber-motion sends for ``move_absolute(velocity=..., acceleration=...)``), driven by a raw
pyserial session: the plant cruises at V / 1.6384 microsteps/s, maxspeed is untouched, a
re-target in motion takes the new speed at once, and out-of-range data is BADDATA."""
from __future__ import annotations

import pytest
import serial

from fakes.plant import Plant, PlantConfig
from fakes.zaber import ACCEL_DATA_PER_USTEP_S2, VELOCITY_DATA_PER_USTEP_S, ZaberEmulator
from timebase.clock import SimClock


@pytest.fixture
def rig():
    plant = Plant(PlantConfig(), clock=SimClock(), seed=3)
    with ZaberEmulator(plant).start() as emu:
        port = serial.Serial(emu.address, 115200, timeout=1.0)
        port.write(b"/1 driver enable\n")
        port.read_until(b"\n")
        yield plant, port
        port.close()
    plant.close()


def ask(port, command: str) -> str:
    port.write(command.encode() + b"\n")
    return port.read_until(b"\n").decode()


def test_move_abs_with_a_velocity_cruises_at_it_and_leaves_maxspeed(rig):
    plant, port = rig
    ns = plant.axes["ns"]
    maxspeed = ask(port, "/1 1 get maxspeed")
    assert ask(port, "/1 1 move abs 90000 16384") == "@01 1 OK BUSY WR 0\r\n"
    plant.clock.sleep(0.2)
    assert ns.velocity == pytest.approx(16384 / VELOCITY_DATA_PER_USTEP_S)       # 10 000
    assert ask(port, "/1 1 move abs 95000 32768") == "@01 1 OK BUSY WR 0\r\n"   # re-target
    plant.clock.sleep(0.001)
    assert 10_000 < ns.velocity < 20_000                                          # ramping up
    plant.clock.sleep(0.2)
    assert ns.velocity == pytest.approx(20_000)
    assert ask(port, "/1 1 get maxspeed").split()[-1] == maxspeed.split()[-1] == "65536"
    plant.clock.sleep(10.0)
    assert ns.position == 95_000 and not ns.moving


def test_move_rel_with_velocity_and_acceleration(rig):
    plant, port = rig
    ns = plant.axes["ns"]
    accel_data = 20                                       # 20 / 1.6384e-4 = 122 070 steps/s^2
    assert ask(port, f"/1 1 move rel 20000 8192 {accel_data}") == "@01 1 OK BUSY WR 0\r\n"
    v0 = ns.velocity                                      # ramping (the reply's wire time in)
    plant.clock.sleep(0.01)
    assert (ns.velocity - v0) / 0.01 == pytest.approx(accel_data / ACCEL_DATA_PER_USTEP_S2, rel=1e-6)
    plant.clock.sleep(0.5)
    assert ns.velocity == pytest.approx(5_000)


@pytest.mark.parametrize("command", ["move abs 1000 0", "move abs 1000 -5", "move abs 1000 1048577",
                                     "move abs 1000 100 0", "move abs 1000 100 5 7", "move rel 10 x"])
def test_out_of_range_velocity_or_acceleration_is_baddata(rig, command):
    plant, port = rig
    assert ask(port, f"/1 1 {command}") == "@01 1 RJ IDLE WR BADDATA\r\n"
    assert not plant.axes["ns"].moving
