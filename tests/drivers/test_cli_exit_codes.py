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


# -- end to end: `bench scan` on a real (not simulated) rig whose first axis cannot be opened --
import re  # noqa: E402
import socket  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
LAB = (ROOT / "rigs" / "example-lab.toml").read_text()
NS_PARAMS = re.compile(r"^params = \{[^\n]*unit = 1 \}$", re.M)     # axis.ns's params line


def _refused_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _scan_on(tmp_path, capsys, driver: str, params: str) -> tuple[int, str]:
    text, n = NS_PARAMS.subn(f"params = {params}", LAB, count=1)
    assert n == 1
    text = text.replace('driver = "modbus-drive"', f'driver = "{driver}"', 1)
    rig = tmp_path / "rig.toml"
    rig.write_text(text)
    code = main(["scan", str(ROOT / "scenes" / "point.toml"), "--rig", str(rig),
                 "--out", str(tmp_path / "out")])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("driver, params, port", [
    ("modbus-drive", '{ port = "/nonexistent/ttyUSB9", profile = "leadshine_cs2rs", unit = 1 }',
     "/nonexistent/ttyUSB9"),
    ("zaber-ascii", '{ port = "socket://127.0.0.1:%d" }', "socket://127.0.0.1:"),
    ("cia402", '{ interface = "no-such-interface", channel = "can9", node_id = 1 }',
     "no-such-interface:can9"),
])
def test_a_port_that_cannot_be_opened_exits_3_naming_device_and_port(tmp_path, capsys, driver,
                                                                     params, port):
    if "%d" in params:
        params = params % _refused_port()
    code, err = _scan_on(tmp_path, capsys, driver, params)
    assert code == 3, err
    assert err.startswith("bench: device fault: axis.ns [") and port in err and err.count("\n") == 1


def test_malformed_params_still_exit_2(tmp_path, capsys):
    code, err = _scan_on(tmp_path, capsys, "zaber-ascii", '{ port = "loop://", axis = 10 }')
    assert code == 2 and "axis" in err and err.count("\n") == 1
