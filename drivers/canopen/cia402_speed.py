"""A CiA 402 drive's moves at a set speed (:class:`drivers.canopen.cia402.Cia402Axis`).

Profile velocity 0x6081 (UNSIGNED32, position units/s: whole units) is the move's cruise
speed, taken with the set-point (CiA 402-2 profile position); 0x607F max profile velocity
bounds it (read once, when first needed). It is written only when it differs from the value
last written: by SDO (``feedback = "sdo"``), or by RPDO2 (0x6081 is PDO-mappable in the EDS;
mapped alone at the first speed change, so stepped scans pay nothing), sent just before the
set-point's RPDO1. ``speed=None`` after a speed writes back the drive's 0x6081 from before
(the rig's ``profile_velocity``, else the value read before the first change).

Functions of the axis (``ax``): its state is the axis's ``_speed_*`` and ``_rpdo2_cob``.
"""
from __future__ import annotations

import math
import struct

from drivers.base import check_speed
from drivers.errors import ConfigurationError


def speed_limit(ax) -> int:
    """0x607F, read once."""
    if ax._speed_max is None:
        ax._speed_max = ax.upload(0x607F, 0, "<I")
    return ax._speed_max


def whole_units(name: str, speed, vmax: float = math.inf, where: str = "0x6081") -> int:
    """``speed`` in whole units/s, at most ``vmax`` (ConfigurationError if bad)."""
    v = check_speed(name, speed, vmax, where)
    value = round(v)
    if value < 1:
        raise ConfigurationError(name, f"speed {v:g} units/s rounds to 0 (0x6081 is whole "
                                 "units/s)", where)
    return value


def speed_value(ax, speed) -> int:
    """The 0x6081 value of a request of ``speed`` units/s (ConfigurationError if bad)."""
    where = ax._where(0x6081)
    v = check_speed(ax.name, speed, math.inf, where)     # a number first: nothing sent
    return whole_units(ax.name, v, speed_limit(ax), where)


def wanted_speed(ax, speed) -> int | None:
    """The 0x6081 this move needs written, or None when the drive already holds it."""
    if speed is None:
        want = ax._speed_normal
    else:
        want = speed_value(ax, speed)
        if ax._speed_normal is None:
            configured = getattr(ax.params, "profile_velocity", None)
            ax._speed_normal = ax._speed_now = (
                int(configured) if configured is not None else ax.upload(0x6081, 0, "<I"))
    return None if want is None or want == ax._speed_now else want


def write_speed(ax, value: int) -> None:
    """0x6081 by SDO, or by RPDO2 where the set-point goes by RPDO1 (mapped first)."""
    if ax._feedback != "sync":
        ax.download(0x6081, 0, value)
    else:
        if ax._rpdo2_cob is None:
            map_rpdo2(ax)
        ax._rpdo_frame(ax._rpdo2_cob, struct.pack("<I", value), "RPDO2")
    ax._speed_now = value


def map_rpdo2(ax) -> None:
    """RPDO2 (0x300 + node, event-driven) mapped to 0x6081 alone (CiA 301 §7.5.2.35-36)."""
    cob = 0x300 + ax.node_id
    ax.download(0x1401, 1, cob | 0x80000000)   # invalid while remapping
    ax.download(0x1401, 2, 255, "<B")          # event-driven: applied on receipt
    ax.download(0x1601, 0, 0, "<B")
    ax.download(0x1601, 1, 0x60810020)
    ax.download(0x1601, 0, 1, "<B")
    ax.download(0x1401, 1, cob)
    ax._rpdo2_cob = cob
