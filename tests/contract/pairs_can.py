"""CAN driver-and-fake pairs for the contract suites: the CiA 402 drive and the CiA 406
encoder, each slave a canopen LocalNode on python-can's ``virtual`` interface (a channel of
its own per pair), each driver opened through its registry name."""
from __future__ import annotations

import itertools
from contextlib import contextmanager

from drivers.registry import driver_class
from fakes.canopen import CanopenRig

_channels = itertools.count()


@contextmanager
def _rig(plant):
    channel = f"contract-can-{next(_channels)}"
    with CanopenRig(plant, channel=channel, drives={"ns": 1, "ew": 2},
                    encoders={"ns": 11, "ew": 12}) as rig:
        yield rig, {"interface": "virtual", "channel": channel, "sdo_timeout": 0.5,
                    "pdo_timeout": 0.2}


@contextmanager
def cia402_axis(plant, role="ns"):
    """A CiA 402 drive per axis (node 1 = ns, node 2 = ew); feedback by SYNC + TPDO1."""
    with _rig(plant) as (rig, bus):
        cls = driver_class("cia402", "axis")
        axis = cls.from_config({**bus, "node_id": 1 if role == "ns" else 2},
                               name=f"cia402-{role}", clock=plant.clock)
        try:
            yield axis
        finally:
            axis.close()


@contextmanager
def cia402_axis_sdo(plant, role="ns"):
    """The same drive with ``feedback = "sdo"`` (statusword and position by SDO upload)."""
    with _rig(plant) as (rig, bus):
        cls = driver_class("cia402", "axis")
        axis = cls.from_config({**bus, "node_id": 1 if role == "ns" else 2, "feedback": "sdo"},
                               name=f"cia402-sdo-{role}", clock=plant.clock)
        try:
            yield axis
        finally:
            axis.close()


@contextmanager
def cia406_encoder(plant, role="ns"):
    """A CiA 406 absolute encoder per axis (node 11 = ns, node 12 = ew)."""
    with _rig(plant) as (rig, bus):
        cls = driver_class("cia406", "encoder")
        enc = cls.from_config({**bus, "node_id": 11 if role == "ns" else 12},
                              name=f"cia406-{role}", clock=plant.clock)
        try:
            yield enc
        finally:
            enc.close()


AXIS_PAIRS = {"cia402": cia402_axis, "cia402-sdo": cia402_axis_sdo}
ENCODER_PAIRS = {"cia406": cia406_encoder}
