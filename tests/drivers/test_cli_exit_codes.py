"""The CLI maps exceptions to exit codes by type: a device fault (any DeviceError, from any
module) exits 3, a driver's ConfigurationError exits 2, both with one line; any other exception
is a bug and is raised with its traceback, whatever module it comes from."""
from __future__ import annotations

import argparse

import pytest

from bench.cli import main
from drivers.errors import ConfigurationError, DeviceTimeout, PortUnavailable


def _run(monkeypatch, exc):
    def command(args):
        raise exc
    monkeypatch.setattr(argparse.ArgumentParser, "parse_args",
                        lambda self, argv=None, namespace=None: argparse.Namespace(func=command))
    return main(["anything"])


@pytest.mark.parametrize("exc", [DeviceTimeout("axis.ns", "no reply within 0.5 s", "get pos"),
                                 PortUnavailable("axis.ns", "cannot open port '/dev/ttyX'", "port")])
def test_device_errors_exit_3_with_one_line(monkeypatch, capsys, exc):
    assert _run(monkeypatch, exc) == 3
    err = capsys.readouterr().err
    assert err == f"bench: device fault: {exc}\n" and "axis.ns" in err


def test_a_device_error_defined_outside_drivers_is_still_a_device_fault(monkeypatch, capsys):
    class Elsewhere(DeviceTimeout):
        pass
    Elsewhere.__module__ = "somewhere.else"
    assert _run(monkeypatch, Elsewhere("truth", "no answer", "a")) == 3


def test_configuration_errors_exit_2_naming_device_and_key(monkeypatch, capsys):
    assert _run(monkeypatch, ConfigurationError("axis.ns", "must be 1..9, got 10", "axis")) == 2
    assert capsys.readouterr().err == "bench: axis.ns [axis]: must be 1..9, got 10\n"


def test_any_other_exception_from_a_driver_is_a_bug_with_a_traceback(monkeypatch):
    class DriverBug(KeyError):
        pass
    DriverBug.__module__ = "drivers.zaber.link"       # what the old mapping took for a fault
    with pytest.raises(DriverBug):
        _run(monkeypatch, DriverBug("who"))
