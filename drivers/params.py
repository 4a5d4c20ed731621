"""Each registered driver's ``params`` table (drivers/registry.py) as a declared model.

A rig file's ``params = {...}`` of a device is validated against its driver's model when the
rig is loaded (bench.scene), before any port opens: an unknown key (with a did-you-mean), a
lenient type (``true`` or ``"3"`` for a node id), a value out of range. The keys, defaults
and ranges are the ones each driver's ``from_config`` documents and checks; ``port`` (and a
CAN ``channel``) may be absent from a simulated rig, whose bench fills them in when it starts.

:data:`PARAMS` maps a driver name to its model, :func:`params_of` validates a params table
against it (what a driver's ``from_config`` can call in place of the drivers/config.py readers);
:func:`check_modbus_profile` loads the Modbus profile a device names and checks that it fits the
driver (drive or encoder, the channel).
Nothing here imports a protocol library.
"""
from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BeforeValidator, Field, model_validator

from drivers.schema import Bounds, Strict, fail, show

# defaults of the drivers (drivers/modbus/link.py, zaber.py, autocollimator.py,
# drivers/canopen/); a test keeps them equal to the drivers' own
MODBUS_BAUDRATE = 115200
MODBUS_TIMEOUT_S = 0.3
MODBUS_RETRIES = 2

Seconds = Annotated[float, Bounds(0.0, 60.0, lo_open=True)]      # a duration in (0, 60] s
Baudrate = Annotated[int, Bounds(300, 4_000_000)]
Retries = Annotated[int, Bounds(0, 10)]
Port = str


def _no_bool(v):
    if isinstance(v, bool):  # Literal[1, -1] alone would take true for 1
        raise fail(None, f"must be one of 1, -1, got {show(v)}")
    return v


Sign = Annotated[Literal[1, -1], BeforeValidator(_no_bool)]


class _Params(Strict):
    """A driver's params table."""


class ZaberParams(_Params):
    """``zaber-ascii``: one axis of a Zaber device on a daisy chain (drivers/zaber.py)."""

    port: Port | None = Field(None, description="device path, PTY path or pyserial URL; "
                                                "filled in by a simulated rig")
    device: Annotated[int, Bounds(1, 99)] = Field(1, description="device address on the chain")
    axis: Annotated[int, Bounds(1, 9)] = 1
    baudrate: Baudrate = 115200
    timeout: Seconds = 0.5
    retries: Retries = 2
    checksum: bool = True
    maxspeed: Annotated[float, Bounds(0.0, lo_open=True)] | None = Field(None, description="microsteps/s, "
                                                       "written to the device on open")
    accel: Annotated[float, Bounds(0.0, lo_open=True)] | None = Field(None, description="microsteps/s^2")


class ElcomatParams(_Params):
    """``elcomat``: an ELCOMAT autocollimator on a serial port (drivers/autocollimator.py)."""

    port: Port | None = None
    baudrate: Baudrate = 9600
    timeout: Seconds = 0.5
    retries: Retries = 2
    mode: Literal["absolute", "relative"] = "absolute"
    scale_x: Annotated[float, Bounds(0.0, lo_open=True)] = 1.0
    scale_y: Annotated[float, Bounds(0.0, lo_open=True)] = 1.0
    sign_x: Sign = 1
    sign_y: Sign = 1
    offset_x_deg: Annotated[float, Bounds()] = 0.0
    offset_y_deg: Annotated[float, Bounds()] = 0.0
    swap_xy: bool = False


class ModbusParams(_Params):
    """``modbus-drive`` / ``modbus-encoder``: a unit on a Modbus RTU line or TCP server
    (drivers/modbus/devices.py), its register map a profile (drivers/profiles)."""

    port: Port | None = Field(None, description="tcp://HOST:PORT or a serial device path")
    unit: Annotated[int, Bounds(0, 247)]
    profile: str = Field(description="a shipped profile name or a profile file's path")
    channel: Annotated[int, Bounds(0, 15)] = 0
    baudrate: Baudrate = MODBUS_BAUDRATE
    parity: Literal["N", "E", "O"] = "N"
    stopbits: Annotated[int, Bounds(1, 2)] = 1
    timeout: Seconds = MODBUS_TIMEOUT_S
    retries: Retries = MODBUS_RETRIES

    @model_validator(mode="after")
    def _port(self):
        if self.port is not None:
            if not self.port:
                raise fail("port", "must be tcp://HOST:PORT or a serial device path, got ''")
            if self.port.startswith("tcp://"):
                host, sep, p = self.port[6:].rpartition(":")
                if not sep or not host or not p.isdigit() or not 0 < int(p) < 65536:
                    raise fail("port", f"expected tcp://HOST:PORT, got '{self.port}'")
        return self


class CanopenParams(_Params):
    """``cia406`` (and the common part of ``cia402``): a node on a CAN bus through python-can
    (drivers/canopen/node.py, cia402.py)."""

    interface: str = Field("socketcan", description="python-can interface (virtual, "
                                                    "socketcan, slcan, ...)")
    channel: str | None = Field(None, description="bus channel (can0); default can0, filled "
                                                  "in by a simulated rig")
    bitrate: Annotated[int, Bounds(1_000, 8_000_000)] = 1_000_000
    bus_options: dict[str, str | int | float | bool] = Field(
        default_factory=dict, description="extra keyword arguments of python-can's bus")
    node_id: Annotated[int, Bounds(1, 127)]
    eds: str | None = Field(None, description="the device's EDS file (default: the copy "
                                              "shipped in drivers/eds)")
    sdo_timeout: Seconds = 0.3
    pdo_timeout: Seconds = 0.1
    retries: Retries = 2
    feedback: Literal["sync", "sdo"] = "sync"

    @model_validator(mode="after")
    def _eds(self):
        if self.eds is not None and not Path(self.eds).is_file():
            raise fail("eds", f"EDS file {self.eds} not found")
        return self


class Cia402Params(CanopenParams):
    """``cia402``: a CiA 402 drive in profile position mode."""

    profile_velocity: Annotated[int, Bounds(1, 2**32 - 1)] | None = Field(None, description="units/s (0x6081)")
    profile_acceleration: Annotated[int, Bounds(1, 2**32 - 1)] | None = Field(None, description="units/s^2")
    profile_deceleration: Annotated[int, Bounds(1, 2**32 - 1)] | None = Field(None, description="units/s^2")
    homing_method: Annotated[int, Bounds(-128, 127)] | None = Field(None, description="written to 0x6098")
    state_timeout: Seconds = 1.0
    stop_timeout: Seconds = 5.0
    poll_interval: Seconds = 0.002


class Cia406Params(CanopenParams):
    """``cia406``: a CiA 406 absolute encoder."""


PARAMS: dict[str, type[_Params]] = {
    "zaber-ascii": ZaberParams,
    "elcomat": ElcomatParams,
    "modbus-drive": ModbusParams,
    "modbus-encoder": ModbusParams,
    "cia402": Cia402Params,
    "cia406": Cia406Params,
}

_PROFILE_KIND = {"modbus-drive": "drive", "modbus-encoder": "encoder"}


def params_of(driver: str, cfg: dict, device: str) -> _Params:
    """``cfg`` (a device's params table) validated against the model of ``driver``: the one
    check a driver's ``from_config`` can make instead of its own readers (drivers/config.py);
    :class:`drivers.errors.ConfigurationError` naming ``device`` and the dotted key."""
    from drivers.errors import ConfigurationError
    from drivers.schema import ValidationError, describe

    model = PARAMS[driver]
    try:
        return model.model_validate({k: v for k, v in cfg.items() if k not in ("driver", "role")})
    except ValidationError as exc:
        key, message = describe(exc, model)
        raise ConfigurationError(device, message, key or None) from None


_profiles: dict = {}  # (path, mtime, size) -> Profile: a rig names one profile several times


def _profile(name: str):
    from drivers.modbus.profile import load_profile, resolve

    path = resolve(name)
    try:
        st = path.stat()
        key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    except OSError:
        return load_profile(name)  # its own error: no such profile
    if key not in _profiles:
        _profiles[key] = load_profile(name)
    return _profiles[key]


def check_modbus_profile(driver: str, params: ModbusParams) -> None:
    """The profile a Modbus device names loads, is of the driver's kind and has its channel;
    else :class:`drivers.errors.ConfigurationError` with ``where`` the params key to blame
    (``profile`` or ``channel``) and the profile file's own error in the message."""
    from drivers.errors import ConfigurationError

    try:
        prof = _profile(params.profile)
    except ConfigurationError as exc:
        raise ConfigurationError(driver, str(exc), "profile") from None
    want = _PROFILE_KIND[driver]
    if prof.kind != want:
        raise ConfigurationError(driver, f"{prof.path} is a {prof.kind} profile; driver "
                                 f"{driver} needs {'an' if want == 'encoder' else 'a'} {want} "
                                 f"profile", "profile")
    if params.channel >= prof.channels:
        raise ConfigurationError(driver, f"channel {params.channel} not in 0.."
                                 f"{prof.channels - 1} of profile {prof.name}", "channel")
