"""Modbus drivers (pymodbus 3.11 sync clients, RTU on a serial line or TCP): a stepper drive
(:class:`ModbusAxis`, registry "modbus-drive") and an absolute encoder (:class:`ModbusEncoder`,
registry "modbus-encoder"), whose register maps are data: one TOML profile per device model in
``drivers/profiles`` (see :mod:`drivers.modbus.profile`). Devices on one port share one
:class:`ModbusLink` (``device.link``), so ``drivers.base.axis_statuses`` / ``read_encoders``
read several axes in one transaction where the map allows: channels of one unit whose
registers are adjacent (the two-channel encoder interface: one FC03 of 4 registers), or a
drive's address-mapped block (Leadshine: position + status in one read). Devices on separate
units cost one transaction per unit — Modbus has no multi-unit read.
"""
from drivers.modbus.devices import ModbusAxis, ModbusEncoder  # noqa: F401
from drivers.modbus.link import LinkSettings, ModbusLink  # noqa: F401
from drivers.modbus.plan import RegisterSpan, SpanRead, plan_reads  # noqa: F401
from drivers.modbus.profile import Profile, load_profile, shipped  # noqa: F401
