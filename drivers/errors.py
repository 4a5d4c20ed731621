"""Typed errors of the drivers, by kind: device faults in one tree, configuration mistakes
outside it.

Every error names the device and, where there is one, the register, object, command or
configuration key involved, so that ``str(err)`` alone tells an operator what failed and
where.

* :class:`DeviceError` and its subclasses are things the *device or its link* did: no answer,
  a garbled answer, a refusal, a lost port, a port or bus that cannot be opened. The bench
  stops every axis on one and exits 3.
* :class:`ConfigurationError` is a mistake in what the driver was *given* (a key of the rig
  file, a value out of range, a profile that does not fit): a ``ValueError``, deliberately not
  a DeviceError, so that no device-fault handler ever takes a configuration mistake for a
  fault of the hardware. The bench reports it as bad input (exit 2).
"""
from __future__ import annotations


class _Located(Exception):
    """``device``, ``where`` and ``message`` of an error, and its text ``device [where]: message``."""

    def __init__(self, device: str, message: str, where: str | None = None):
        self.device = device
        self.where = where
        self.message = message
        loc = f"{device}" + (f" [{where}]" if where else "")
        super().__init__(f"{loc}: {message}")


class DeviceError(_Located, Exception):
    """Base of every device fault. ``device`` names the device, ``where`` the register/command."""


class DeviceTimeout(DeviceError, TimeoutError):
    """The device did not answer in time (after the retries the protocol allows)."""


class ProtocolError(DeviceError):
    """The answer was malformed: garbled bytes, bad CRC, unexpected frame or identifier."""


class DeviceFault(DeviceError):
    """The device answered but reports a fault: exception response, EMCY, stall, alarm."""


class UnsupportedCommand(DeviceFault):
    """The device has no way to do what was asked (a move at a set speed on a drive whose
    protocol has no speed command): refused before anything is sent."""


class DeviceDisconnected(DeviceError, ConnectionError):
    """The link to the device is gone (port closed, socket reset, bus down)."""


class PortUnavailable(DeviceError, ConnectionError):
    """The port or bus could not be opened (no such serial device, TCP connection refused,
    CAN interface or channel that fails): the same type on every bus. ``where`` is the
    configuration key naming the port (``port``, or ``interface/channel`` on CAN)."""


class ConfigurationError(_Located, ValueError):
    """A driver was configured with values it cannot use (a rig key, a profile key, a value
    out of range). Not a DeviceError: ``device`` names the device (or the profile file),
    ``where`` the key."""
