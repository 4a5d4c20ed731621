"""The CiA 402 drive fake's profile velocity, driven by canopen's own SDO client: 0x6081 is
the cruise speed of the set-point it is taken with (limited to 0x607F), a set-point with
"change set immediately" (controlword bit 5) replaces a move in progress at once, at its own
speed and without stopping, and one without it waits in the buffer until the move in
progress is done (CiA 402-2 profile position, bits 4/5/9; as tabled in Roboteq's SBL2360
data sheet §3.1.1 Table 9: bit 5 = 0 "positioning shall be completed (target reached)
before the next one gets started", bit 5 = 1 "next positioning shall be started
immediately")."""
from __future__ import annotations

import pytest

import test_canopen_fake as base

plant, rig, client = base.plant, base.rig, base.client      # the fixtures of the fake's suite
_advance_until, _enable = base._advance_until, base._enable


def _cruise(plant, dt=0.05) -> float:
    pa = plant.axes["ns"]
    x0 = pa.position
    plant.clock.sleep(dt)
    return (pa.position - x0) / dt


def test_profile_velocity_is_the_set_points_cruise_speed_and_bit_5_replaces_at_once(client, plant):
    sdo, ns = client.drive.sdo, plant.axes["ns"]
    _enable(sdo)
    sdo[0x6081].raw = 6_000
    sdo[0x607A].raw = 80_000
    sdo[0x6040].raw = 0x3F               # new set-point, change set immediately
    sdo[0x6040].raw = 0x2F
    plant.clock.sleep(0.2)
    assert ns.velocity == pytest.approx(6_000)
    assert _cruise(plant) == pytest.approx(6_000, rel=1e-2)
    sdo[0x6081].raw = 15_000             # taken with the next set-point, not before
    plant.clock.sleep(0.05)
    assert ns.velocity == pytest.approx(6_000)
    sdo[0x607A].raw = 90_000
    sdo[0x6040].raw = 0x3F
    seen = []
    for _ in range(30):
        seen.append(ns.velocity)
        plant.clock.sleep(0.001)
    assert min(seen) > 5_000             # no stop in between
    plant.clock.sleep(0.1)
    assert ns.velocity == pytest.approx(15_000)
    assert sdo[0x6041].raw & 0x1000      # acknowledged


def test_without_bit_5_the_new_set_point_waits_for_the_move_in_progress(client, plant):
    sdo, ns = client.drive.sdo, plant.axes["ns"]
    _enable(sdo)
    sdo[0x6081].raw = 20_000
    sdo[0x607A].raw = 10_000
    sdo[0x6040].raw = 0x1F
    sdo[0x6040].raw = 0x0F
    sdo[0x6081].raw = 5_000
    sdo[0x607A].raw = 30_000
    sdo[0x6040].raw = 0x1F               # buffered: the first move goes on at 20 000
    plant.clock.sleep(0.1)
    assert ns.velocity == pytest.approx(20_000) and ns.target == 10_000
    assert _advance_until(plant, lambda: sdo[0x6041].raw and ns.target == 30_000, dt=0.005)
    plant.clock.sleep(0.2)
    assert ns.velocity == pytest.approx(5_000)   # the buffered set-point's own speed


def test_profile_velocity_is_limited_to_the_max_profile_velocity(client, plant):
    sdo, ns = client.drive.sdo, plant.axes["ns"]
    _enable(sdo)
    vmax = sdo[0x607F].raw
    sdo[0x6081].raw = vmax * 3
    sdo[0x607A].raw = 100_000
    sdo[0x6040].raw = 0x3F
    plant.clock.sleep(0.5)
    assert ns.velocity == pytest.approx(vmax)
