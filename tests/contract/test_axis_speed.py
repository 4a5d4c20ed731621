"""Moves at a set speed (``Axis.move_to(steps, speed)``, drivers/base.py), run against every
registered axis pair: the plant cruises at the speed the driver says the device runs
(``quantize_speed``), a re-target in motion carries on without stopping, ``speed=None``
goes back to the maximum speed, bad speeds are refused before anything is sent, and a
move at an unchanged speed costs what a move without one costs (transactions printed)."""
from __future__ import annotations

import math

import pytest

from drivers.base import link_requests
from drivers.errors import ConfigurationError, UnsupportedCommand

from test_axis_contract import wait_stopped


def _requests(axis) -> int:
    return sum(n or 0 for n in link_requests([axis]).values())


def _cruise(plant, role, dt=0.05, n=4) -> tuple[float, float]:
    """(lowest, highest) plant velocity, and the position slope, over ``n`` steps of ``dt``."""
    pa = plant.axes[role]
    vs, xs = [], []
    for _ in range(n + 1):
        vs.append(pa.velocity)
        xs.append(pa.position)
        plant.clock.sleep(dt)
    slope = (xs[-1] - xs[0]) / (n * dt)
    return min(vs), max(vs), slope


def _need_speed(axis):
    if not axis.supports_speed:
        with pytest.raises(UnsupportedCommand) as err:
            axis.move_to(1000, speed=1000.0)
        assert axis.name in str(err.value) and "\n" not in str(err.value)
        pytest.skip(f"{axis.name}: no speed command ({axis.speed_unsupported_reason})")


def test_a_move_at_a_set_speed_cruises_at_the_quantized_speed(axis, plant, role):
    axis.enable()
    _need_speed(axis)
    asked = 12_345.6
    q = axis.quantize_speed(asked)
    assert q > 0 and abs(q - asked) <= 0.02 * asked      # a resolution, not another speed
    axis.move_to(60_000, speed=asked)
    plant.clock.sleep(0.2)                               # past the ramp (30 ms at 400 000)
    lo, hi, slope = _cruise(plant, role)
    assert lo == pytest.approx(q, rel=1e-9) and hi == pytest.approx(q, rel=1e-9)
    assert slope == pytest.approx(q, rel=2e-3)
    assert wait_stopped(axis, plant.clock).position == 60_000


def test_retargeting_in_motion_changes_speed_without_stopping(axis, plant, role):
    axis.enable()
    _need_speed(axis)
    pa = plant.axes[role]
    axis.move_to(40_000, speed=8_000.0)
    plant.clock.sleep(0.3)
    assert pa.velocity == pytest.approx(axis.quantize_speed(8_000.0), rel=1e-9)
    axis.move_to(90_000, speed=16_000.0)                 # re-target: faster, further
    seen = []
    for _ in range(100):                                  # 0.1 s, every millisecond
        seen.append(pa.velocity)
        plant.clock.sleep(0.001)
    assert min(seen) > 7_000.0                            # never stopped in between
    lo, hi, _ = _cruise(plant, role)
    assert lo == pytest.approx(axis.quantize_speed(16_000.0), rel=1e-9) == hi
    axis.move_to(60_000, speed=4_000.0)                   # re-target behind: decelerate, turn
    assert wait_stopped(axis, plant.clock).position == 60_000


def test_speed_none_goes_back_to_the_maximum_speed(axis, plant, role):
    axis.enable()
    _need_speed(axis)
    pa = plant.axes[role]
    vmax = pa.config.max_speed
    axis.move_to(-20_000, speed=5_000.0)
    wait_stopped(axis, plant.clock)
    axis.move_to(100_000)                                 # no speed: the usual profile
    plant.clock.sleep(0.5)
    lo, hi, _ = _cruise(plant, role, dt=0.02)
    assert lo == pytest.approx(vmax, rel=1e-9) == hi
    assert wait_stopped(axis, plant.clock).position == 100_000


@pytest.mark.parametrize("bad", [0, -100.0, math.nan, math.inf, 1e12, "fast", True])
def test_bad_speeds_are_refused_in_one_line_and_nothing_is_sent(axis, plant, bad):
    axis.enable()
    _need_speed(axis)
    before = _requests(axis)
    with pytest.raises(ConfigurationError) as err:
        axis.move_to(10_000, speed=bad)
    text = str(err.value)
    assert axis.name in text and "speed" in text and "\n" not in text
    with pytest.raises(ConfigurationError):
        axis.quantize_speed(bad)
    assert _requests(axis) == before
    assert not plant.axes["ns"].moving


def test_a_speed_costs_transactions_only_when_it_changes(axis, plant, role, capsys):
    axis.enable()
    _need_speed(axis)
    axis.move_to(1_000)
    wait_stopped(axis, plant.clock)

    def cost(steps, speed=None) -> int:
        n = _requests(axis)
        axis.move_to(steps, speed=speed)
        used = _requests(axis) - n
        wait_stopped(axis, plant.clock)
        return used

    plain = cost(2_000)
    first = cost(3_000, 9_000.0)
    same = cost(4_000, 9_000.0)
    back = cost(5_000)
    again = cost(6_000)
    assert same == plain and again == plain
    assert first >= plain and back >= plain
    with capsys.disabled():
        print(f"\n{axis.name}: transactions per move: no speed {plain}, new speed {first}, "
              f"same speed {same}, back to none {back}")
