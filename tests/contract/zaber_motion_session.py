"""One zaber-motion session against the Zaber fake, run by tests/contract/test_zaber_motion.py
under tests/contract/netguard.py (never imported by the suite: zaber-motion's native core is
loaded only in this process, whose network the guard watches).

    python zaber_motion_session.py PTY SCENARIO

Prints one JSON object: what zaber-motion returned, for the test to hold against the plant
and the fake's transcript. Scenarios: ``drive`` (detect, enable, home, absolute and relative
moves, a velocity move and stop, position and encoder reads), ``limits`` (move max / min),
``alerts`` (comm.alert on; the alert zaber-motion receives when a move ends), ``speed``
(``move_absolute`` with a velocity, then ``settings.set('maxspeed')`` and a move) and ``canary``
(device identification with zaber-motion's default device database: it must try the
network, and the guard must catch it). Units are native (microsteps, velocity data) and
devices are not identified, except in ``canary``: identification needs Zaber's database.
"""
from __future__ import annotations

import json
import os
import sys
import threading
import time


def _samples(axis, t0: float) -> list:
    """(seconds since t0, position) every 50 ms for 0.6 s, the axis moving all along."""
    out = []
    for _ in range(12):
        time.sleep(0.05)
        out.append([time.monotonic() - t0, axis.get_position()])
    return out


def main(pty: str, scenario: str) -> dict:
    from zaber_motion import DeviceDbSourceType, Library
    from zaber_motion.ascii import Connection

    Library.disable_device_db_store()           # no cache files under $HOME
    if scenario != "canary":                    # its own setting, pointed at the guard too
        Library.set_device_db_source(DeviceDbSourceType.WEB_SERVICE,
                                     os.environ["NETGUARD_URL"] + "/device-db")
    out: dict = {"scenario": scenario}
    with Connection.open_serial_port(pty) as conn:
        if scenario == "alerts":
            got: list = []
            done = threading.Event()

            def on_alert(event):
                got.append([event.device_address, event.axis_number, event.status,
                            event.warning_flag])
                done.set()

            conn.alert.subscribe(on_alert)
            conn.enable_alerts()
        try:
            devices = conn.detect_devices(identify_devices=(scenario == "canary"))
        except Exception as exc:                # canary: the database fetch fails
            out["error"] = f"{type(exc).__name__}: {exc}"
            return out
        out["devices"] = [d.device_address for d in devices]
        axis = devices[0].get_axis(1)
        axis.driver_enable()
        axis.home()
        out["homed_at"] = axis.get_position()
        if scenario == "drive":
            axis.move_absolute(12800)
            out["after_abs"] = axis.get_position()
            axis.move_relative(-2800)
            out["after_rel"] = axis.get_position()
            t0 = time.monotonic()
            axis.move_velocity(20000)
            time.sleep(0.3)
            out["vel_pos"] = axis.get_position()
            out["vel_elapsed_s"] = time.monotonic() - t0
            out["vel_busy"] = axis.is_busy()
            axis.stop()
            out["stopped_at"] = axis.get_position()
            out["stopped_busy"] = axis.is_busy()
            out["encoder_pos"] = axis.settings.get("encoder.pos")
            out["flags"] = sorted(axis.warnings.get_flags())
        elif scenario == "limits":
            axis.move_max()
            out["max"] = axis.get_position()
            out["limit_max"] = axis.settings.get("limit.max")
            axis.move_min()
            out["min"] = axis.get_position()
            out["limit_min"] = axis.settings.get("limit.min")
        elif scenario == "alerts":
            done.clear()
            got.clear()
            axis.move_absolute(6400, wait_until_idle=False)
            out["alert_seen"] = done.wait(5.0)
            out["alerts"] = got
            out["after_alert"] = axis.get_position()
        elif scenario == "speed":               # a move at a set speed: both of its ways
            t0 = time.monotonic()
            axis.move_absolute(100000, wait_until_idle=False, velocity=8192)
            out["speed_samples"] = _samples(axis, t0)
            axis.stop()
            axis.settings.set("maxspeed", 4096)
            t0 = time.monotonic()
            axis.move_absolute(-100000, wait_until_idle=False)
            out["maxspeed_samples"] = _samples(axis, t0)
            axis.stop()
            out["maxspeed"] = axis.settings.get("maxspeed")
    return out


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1], sys.argv[2])))
