"""drivers/config readers: denormal, non-finite and out-of-range numbers in a device's
params are ConfigurationErrors naming the device and the key."""
from __future__ import annotations

import math

import pytest

from drivers.config import cfg_int, cfg_number, cfg_seconds
from drivers.errors import ConfigurationError


@pytest.mark.parametrize("v", [5e-324, 1e-310, -1e-309, math.nan, math.inf, "0.3", True])
def test_number_refuses_denormal_non_finite_and_non_numbers(v):
    with pytest.raises(ConfigurationError, match=r"axis\.ns \[latency_s\]"):
        cfg_number("axis.ns", {"latency_s": v}, "latency_s", 0.0)


@pytest.mark.parametrize("v", [5e-324, 1e-310, 0.0, -0.1, 60.5, math.nan, math.inf, True])
def test_seconds_refuses_denormal_zero_and_out_of_range(v):
    with pytest.raises(ConfigurationError, match=r"must be a number of seconds in \(0, 60\]"):
        cfg_seconds("encoder.ew", {"timeout": v}, "timeout", 0.3)


def test_good_values_pass_through():
    assert cfg_seconds("d", {"timeout": 2.2250738585072014e-308}, "timeout", 1) > 0
    assert cfg_number("d", {}, "x", -1e300) == -1e300
    assert cfg_int("d", {"n": 3}, "n", 1, 0, 5) == 3
    with pytest.raises(ConfigurationError):
        cfg_int("d", {"n": 2 ** 70}, "n", 1, 0, 5)
