"""Drivers by name, imported lazily (the python-can way), so a rig pulls in only the
protocol libraries it uses. A rig file names a driver by one of these keys; nothing is
imported by a name a file gives except through this table.

Every driver class has ``from_config(cfg: dict, *, name: str, clock) -> instance``, where
``cfg`` is the device's table from the rig file (keys documented on each class); devices
that share a port or bus share one link object (``instance.link``).
"""
from __future__ import annotations

import importlib

DRIVERS: dict[str, tuple[str, str, str]] = {
    # name:            (module, class, kind)
    "zaber-ascii":     ("drivers.zaber", "ZaberAxis", "axis"),
    "elcomat":         ("drivers.autocollimator", "ElcomatSensor", "truth"),
    "modbus-drive":    ("drivers.modbus", "ModbusAxis", "axis"),
    "modbus-encoder":  ("drivers.modbus", "ModbusEncoder", "encoder"),
    "cia402":          ("drivers.canopen", "Cia402Axis", "axis"),
    "cia406":          ("drivers.canopen", "Cia406Encoder", "encoder"),
}


def driver_class(name: str, kind: str | None = None):
    """The driver class registered as ``name`` (ValueError naming the choices if unknown)."""
    try:
        module, cls, k = DRIVERS[name]
    except KeyError:
        raise ValueError(f"unknown driver {name!r}; known: {', '.join(sorted(DRIVERS))}") from None
    if kind is not None and k != kind:
        raise ValueError(f"driver {name!r} is a {k} driver, not a {kind} driver")
    return getattr(importlib.import_module(module), cls)
