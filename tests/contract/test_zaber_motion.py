"""zaber-motion, Zaber's own client library, judges the Zaber ASCII fake: it connects with
``Connection.open_serial_port`` to the fake's PTY, finds the devices with
``detect_devices(identify_devices=False)`` and drives an axis in native units (enable, home,
absolute and relative moves, a velocity move and stop, position and encoder reads, move
max / min, alerts), and the test holds what it reports against the plant and the fake's
transcript: every reply the fake sent it is ``OK``.

No network, and a test fails on any connection that is not loopback
---------------------------------------------------------------------
zaber-motion is a native (Go) core: Python socket patches do not see its connections. So
each session runs in a child process under ``tests/contract/netguard.py``:

* **A fresh network namespace when the machine allows one** (``unshare --net``: root, or
  unprivileged user namespaces). Its only interface is a loopback, so nothing can leave the
  machine whatever the library does; the guard brings that loopback up for its listener.
* **A recording listener on 127.0.0.1** that every HTTP(S) request is pointed at, through
  ``HTTP_PROXY`` / ``HTTPS_PROXY`` / ``ALL_PROXY`` (Go's net/http honours them) and through
  zaber-motion's own setting, ``Library.set_device_db_source(WEB_SERVICE, <listener>)``
  (the device database is the one thing it fetches). Any connection the listener takes fails
  the test (the guard exits 3 and the report names the connection).
* **The canary** (namespace only) proves the listener sees zaber-motion's real traffic: with
  its default database source, ``identify_devices=True`` must show up at the listener as
  ``CONNECT api.zaber.io:443``, and the test fails if it does not.

Without a namespace (a CI runner that refuses ``unshare``) the proxies and the database
setting still hold every request the library makes over HTTP to loopback, and the canary is
skipped rather than run where a connection the proxies miss could leave the machine.
"""
from __future__ import annotations

import functools
import math
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from fakes.plant import AxisConfig, Plant, PlantConfig
from fakes.zaber import ZaberEmulator
from fakes.zaber.device import VELOCITY_DATA_PER_USTEP_S
from timebase.clock import RealClock

HERE = Path(__file__).parent
GUARD, SESSION = HERE / "netguard.py", HERE / "zaber_motion_session.py"

pytestmark = pytest.mark.slow


@functools.lru_cache(maxsize=None)
def _namespace() -> bool:
    """Whether this machine gives a process a network namespace of its own."""
    try:
        return subprocess.run(["unshare", "--net", "true"], capture_output=True,
                              timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


def test_zaber_motion_is_installed():
    """The pinned client (constraints.txt, the ``test`` extra): its absence is a failure."""
    assert importlib.util.find_spec("zaber_motion") is not None, \
        "zaber-motion is missing: pip install -c constraints.txt -e '.[test]'"


def run_session(address: str, scenario: str, tmp_path: Path) -> tuple[dict | None, dict]:
    """The session's JSON output (None if it printed none) and the guard's report."""
    report = tmp_path / f"netguard-{scenario}.json"
    guard = [sys.executable, str(GUARD)] + (["--bring-up-lo"] if _namespace() else [])
    command = guard + [str(report), "--", sys.executable, str(SESSION), address, scenario]
    if _namespace():
        command = ["unshare", "--net"] + command
    proc = subprocess.run(command, capture_output=True, text=True, timeout=120)
    guard_report = json.loads(report.read_text())
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    out = json.loads(lines[-1]) if lines else None
    guard_report["returncode"], guard_report["stderr"] = proc.returncode, proc.stderr[-2000:]
    return out, guard_report


def _rig(config: PlantConfig):
    plant = Plant(config, clock=RealClock(), seed=5)
    transcript: list = []
    emu = ZaberEmulator(plant, {1: ("ns", "ew")}, transcript=transcript).start()
    try:
        yield plant, emu, transcript
    finally:
        emu.close()
        plant.close()


@pytest.fixture
def rig():
    yield from _rig(PlantConfig())


@pytest.fixture
def narrow_rig():
    """The plant with a travel of +-4 degrees (hard limits at +-5): ``move max`` / ``move min``
    cross it in real time, about 0.4 s a leg instead of 2.6 s on the default +-29 degrees."""
    yield from _rig(PlantConfig(ns=AxisConfig(hard_limit_rad=math.radians(5.0)),
                                ew=AxisConfig(hard_limit_rad=math.radians(5.0))))


def _session(rig, scenario, tmp_path) -> dict:
    plant, emu, transcript = rig
    out, report = run_session(emu.address, scenario, tmp_path)
    assert report["connections"] == [], f"zaber-motion tried the network: {report['connections']}"
    assert report["returncode"] == 0 and out is not None, report["stderr"]
    replies = [line for d, line in transcript if d == "tx" and line.startswith(b"@")]
    assert replies and all(b" OK " in r for r in replies), \
        [r for r in replies if b" OK " not in r]        # the fake declined nothing it sent
    return out


def _sent(transcript) -> list[str]:
    """The commands zaber-motion sent, without address, axis and message id."""
    out = []
    for d, line in transcript:
        if d == "rx":
            words = line.decode().lstrip("/").rsplit(":", 1)[0].split()
            while words and (words[0].isdigit() or words[0] == "--"):
                words.pop(0)
            out.append(" ".join(words))
    return out


def test_detect_home_move_velocity_stop_and_read(rig, tmp_path):
    plant, emu, transcript = rig
    out = _session(rig, "drive", tmp_path)
    ns = plant.axes["ns"]
    assert out["devices"] == [1]
    assert out["homed_at"] == 0 and ns.homed
    assert out["after_abs"] == 12800 and out["after_rel"] == 10000
    # move vel 20000 (data) = 12 207 microsteps/s from rest: no further than that in the time
    v = 20000 / VELOCITY_DATA_PER_USTEP_S
    assert out["vel_busy"] is True
    assert 10000 < out["vel_pos"] <= 10000 + v * out["vel_elapsed_s"]
    assert out["stopped_at"] > out["vel_pos"] and out["stopped_busy"] is False
    assert ns.position == out["stopped_at"] and not ns.moving
    assert out["encoder_pos"] == out["stopped_at"]       # no step lost
    # the stop interrupted the velocity move (NI); zaber-motion's wait cleared it
    assert out["flags"] == []
    assert any(d == "tx" and b" 01 NI" in line for d, line in transcript)
    sent = _sent(transcript)
    for command in ("", "get comm.packet.size.max", "driver enable", "home", "move abs 12800",
                    "move rel -2800", "move vel 20000", "stop", "get pos", "get encoder.pos"):
        assert command in sent


def test_move_max_and_min_reach_the_travel_limits(narrow_rig, tmp_path):
    plant, emu, transcript = narrow_rig
    out = _session(narrow_rig, "limits", tmp_path)
    cfg = plant.axes["ns"].config
    assert out["max"] == out["limit_max"] == cfg.soft_max_steps
    assert out["min"] == out["limit_min"] == cfg.soft_min_steps
    assert plant.axes["ns"].position == cfg.soft_min_steps
    assert {"move max", "move min"} <= set(_sent(transcript))


def test_alerts_enabled_by_zaber_motion_arrive_when_the_move_ends(rig, tmp_path):
    plant, emu, transcript = rig
    out = _session(rig, "alerts", tmp_path)
    assert "set comm.alert 1" in _sent(transcript)
    assert emu.devices[1].alerts
    assert out["alert_seen"] and out["alerts"][-1] == [1, 1, "IDLE", "--"]
    assert out["after_alert"] == 6400
    alerts = [line for d, line in transcript if d == "tx" and line.startswith(b"!")]
    assert alerts[-1] == b"!01 1 IDLE --\r\n"


@pytest.mark.skipif(not _namespace(), reason="the canary runs only inside a network namespace")
def test_canary_the_guard_sees_zaber_motion_reach_for_its_database(rig, tmp_path):
    plant, emu, transcript = rig
    out, report = run_session(emu.address, "canary", tmp_path)
    assert report["namespace"] is True
    assert report["returncode"] == 3                     # the guard failed the session
    assert any("CONNECT api.zaber.io:443" in c for c in report["connections"]), report
    assert out is not None and "DeviceDbFailed" in out["error"]


def test_the_guard_fails_a_command_that_makes_any_connection(tmp_path):
    """The guard's own check, without zaber-motion and without a namespace: a request made
    through the environment's proxies lands at the listener, is recorded, and fails the run
    (urllib honours the proxies and leaves the name to them: nothing resolves or leaves)."""
    report = tmp_path / "guard.json"
    fetch = ("import urllib.request\n"
             "try:\n    urllib.request.urlopen('http://device-db.example.invalid/x', timeout=5)\n"
             "except Exception as exc:\n    print(type(exc).__name__)\n")
    proc = subprocess.run([sys.executable, str(GUARD), str(report), "--", sys.executable, "-c",
                           fetch], capture_output=True, text=True, timeout=60)
    seen = json.loads(report.read_text())
    assert proc.returncode == 3 and seen["status"] == 0
    assert len(seen["connections"]) == 1
    assert seen["connections"][0].split(" ", 1)[1] == "GET http://device-db.example.invalid/x HTTP/1.1"
    assert "HTTPError" in proc.stdout                    # refused by the listener (403)


def test_move_absolute_at_a_velocity_cruises_at_it(rig, tmp_path):
    """zaber-motion's ``move_absolute(velocity=8192)`` (native velocity data) is ``move abs N
    8192`` on the wire, and the plant cruises at 8192 / 1.6384 = 5000 microsteps/s; its
    ``settings.set('maxspeed', 4096)`` then a plain ``move_absolute`` cruises at 2500."""
    plant, emu, transcript = rig
    out = _session(rig, "speed", tmp_path)
    sent = _sent(transcript)
    assert "move abs 100000 8192" in sent and "set maxspeed 4096" in sent \
        and "move abs -100000" in sent
    for key, speed in (("speed_samples", 8192 / VELOCITY_DATA_PER_USTEP_S),
                       ("maxspeed_samples", 4096 / VELOCITY_DATA_PER_USTEP_S)):
        (t0, x0), (t1, x1) = out[key][2], out[key][-1]      # past the ramp (about 10 ms)
        slope = abs(x1 - x0) / (t1 - t0)
        assert slope == pytest.approx(speed, rel=0.1), (key, out[key])  # real time: its jitter
    assert out["maxspeed"] == 4096
