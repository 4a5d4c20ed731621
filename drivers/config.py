"""Typed reading of one device's table from the rig file, key by key.

Each reader returns the value of ``key`` (or ``default`` when it is absent) or raises a
:class:`~drivers.errors.ConfigurationError` naming the device and the key: a string where a
number belongs, NaN or infinity, a value out of range, never a bare ``ValueError``.

A rig file's params are checked before this, when the rig is loaded, against each driver's
declared model (:mod:`drivers.params`, strict: the same keys and ranges). These readers remain
for the drivers' ``from_config`` (a driver built in code, without a rig file) until each
driver validates with :func:`drivers.params.params_of` instead; then they can go.
"""
from __future__ import annotations

import math
import sys

from drivers.errors import ConfigurationError


def _denormal(v) -> bool:
    """A float too small to be a normal number (0 < |v| < 2.2e-308): no setting means one."""
    return isinstance(v, float) and v != 0.0 and abs(v) < sys.float_info.min


def cfg_int(name: str, cfg: dict, key: str, default, lo: int, hi: int) -> int:
    """An integer in [lo, hi] (booleans refused)."""
    v = cfg.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise ConfigurationError(name, f"must be an integer in [{lo}, {hi}], got {v!r}", key)
    return v


def cfg_seconds(name: str, cfg: dict, key: str, default) -> float:
    """A duration in seconds, in (0, 60]."""
    v = cfg.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v <= 60 or _denormal(v):
        raise ConfigurationError(name, f"must be a number of seconds in (0, 60], got {v!r}", key)
    return float(v)


def cfg_number(name: str, cfg: dict, key: str, default) -> float:
    """A finite number (NaN and infinity refused)."""
    v = cfg.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigurationError(name, f"must be a finite number, got {v!r}", key)
    if _denormal(v):
        raise ConfigurationError(name, f"must not be a denormal number, got {v!r}", key)
    return float(v)


def cfg_bool(name: str, cfg: dict, key: str, default: bool) -> bool:
    """A boolean (``true``/``false`` in TOML; the string "false" is refused, not truthy)."""
    v = cfg.get(key, default)
    if not isinstance(v, bool):
        raise ConfigurationError(name, f"must be true or false, got {v!r}", key)
    return v


def cfg_choice(name: str, cfg: dict, key: str, default, choices):
    """One of ``choices``."""
    v = cfg.get(key, default)
    if v not in choices:
        raise ConfigurationError(name, f"must be one of {', '.join(map(str, choices))}, got {v!r}", key)
    return v
