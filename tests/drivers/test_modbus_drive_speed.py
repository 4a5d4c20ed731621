"""The Modbus drive driver's speed from its profile: a profile without ``[speed]`` refuses a
move at a set speed in one line naming the device and the profile's reason, before anything is
sent; the Leadshine profile's rpm word is whole rpm at its pulses per revolution."""
from __future__ import annotations

import re

import pytest

from drivers.base import link_requests
from drivers.errors import UnsupportedCommand
from drivers.modbus.profile import PROFILE_DIR, load_profile
from drivers.registry import driver_class
from fakes.modbus_server import ModbusEmulator
from fakes.plant import Plant, PlantConfig
from timebase.clock import SimClock


@pytest.fixture
def plant():
    p = Plant(PlantConfig(), clock=SimClock(), seed=3)
    yield p
    p.close()


def _no_speed_profile(tmp_path):
    text = (PROFILE_DIR / "arcus_titan.toml").read_text()
    text = 'no_speed = "the lab\'s firmware has no Target Vel"\n' + \
        re.sub(r"(?ms)^\[speed\].*?\n\n", "", text)       # a top-level key, before the tables
    p = tmp_path / "titan_no_speed.toml"
    p.write_text(text)
    assert load_profile(p).speed is None
    return p


def test_a_profile_without_speed_refuses_a_speed_in_one_line(tmp_path, plant):
    path = _no_speed_profile(tmp_path)
    with ModbusEmulator(plant, {1: ("arcus-titan", "ns")}, transport="tcp") as emu:
        ax = driver_class("modbus-drive", "axis").from_config(
            {"port": emu.address, "profile": str(path), "unit": 1, "timeout": 0.5},
            name="titan-ns", clock=plant.clock)
        try:
            assert ax.supports_speed is False
            ax.enable()
            before = sum(link_requests([ax]).values())
            with pytest.raises(UnsupportedCommand) as err:
                ax.move_to(5_000, speed=2_000.0)
            text = str(err.value)
            assert text.startswith("titan-ns [move_to speed]: cannot move at a set speed: ")
            assert "the lab's firmware has no Target Vel" in text and "\n" not in text
            with pytest.raises(UnsupportedCommand):
                ax.quantize_speed(2_000.0)
            with pytest.raises(UnsupportedCommand, match="the lab's firmware has no Target Vel"):
                type(ax).speed_for({"profile": str(path)}, 2_000.0, name="titan-ns")
            assert sum(link_requests([ax]).values()) == before      # nothing sent
            ax.move_to(5_000)                                        # without one: as ever
            plant.clock.sleep(2.0)
            assert plant.axes["ns"].position == 5_000
        finally:
            ax.close()


def test_leadshine_speed_resolution_is_whole_rpm():
    sp = load_profile("leadshine_cs2rs").speed
    assert sp is not None and sp.unit == "rpm" and sp.pulses_per_rev == 12_800
    assert sp.steps_s(1) == pytest.approx(12_800 / 60)            # 213.3 steps/s a rpm
    assert sp.units(12_345.6) == 58 and sp.steps_s(58) == pytest.approx(12_373.33, abs=0.01)
