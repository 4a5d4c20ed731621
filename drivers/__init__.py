"""Device drivers for the scan-mirror bench: stepper axes, encoders and truth sensors.

The bench talks to devices only through the small interfaces of :mod:`drivers.base`.
Concrete drivers are looked up by name in :mod:`drivers.registry` and imported lazily,
so a rig that uses no CAN device never imports python-can.
"""
from drivers.base import (  # noqa: F401
    Axis,
    AxisStatus,
    Encoder,
    EncoderReading,
    TruthSensor,
    TruthReading,
)
from drivers.errors import (  # noqa: F401
    DeviceError,
    DeviceTimeout,
    ProtocolError,
    DeviceFault,
    UnsupportedCommand,
    DeviceDisconnected,
    PortUnavailable,
    ConfigurationError,
)
