"""A Zaber axis (one axis of one device of a daisy chain), the :class:`~drivers.base.Axis`
the bench drives. Its requests go through the chain's shared :class:`~drivers.zaber.link.ZaberLink`.
"""
from __future__ import annotations

from drivers.base import Axis, AxisStatus, check_speed
from drivers.params import ZaberParams, params_of
from drivers.errors import (ConfigurationError, DeviceDisconnected, DeviceFault, DeviceTimeout,
                            PortUnavailable, ProtocolError)
from drivers.zaber.link import ZaberLink
from drivers.zaber.protocol import (_POS_LIMIT, _POS_MIN, ACCEL_DATA_PER_USTEP_S2, FAULT_NAMES,
                                    MAX_VELOCITY_DATA, VELOCITY_DATA_PER_USTEP_S, Reply)

_tuple_new = tuple.__new__


class ZaberAxis(Axis):
    """One axis (``axis`` 1..9) of the Zaber device at address ``device`` (1..99) on ``link``.

    Positions are microsteps (the device's default resolution of 64 per full step).
    """

    def __init__(self, link: ZaberLink, device: int = 1, axis: int = 1, *, name: str | None = None,
                 clock=None, owns_link: bool = True):
        if not 1 <= int(device) <= 99:
            raise ConfigurationError(name or "zaber", f"device address must be 1..99, got {device!r}", "device")
        if not 1 <= int(axis) <= 9:
            raise ConfigurationError(name or "zaber", f"axis must be 1..9, got {axis!r}", "axis")
        self.link, self.device, self.axis = link, int(device), int(axis)
        self.name = name or f"{link.name} {self.device}/{self.axis}"
        self.clock = clock or link.clock
        self._owns_link = owns_link
        self._target: int | None = None
        self._closed = False
        if owns_link:
            link.acquire()

    @classmethod
    def from_config(cls, cfg: dict, *, name: str, clock=None) -> "ZaberAxis":
        """Keys: ``port`` (device path, PTY path or pyserial URL), ``device`` (1),
        ``axis`` (1), ``baudrate`` (115200), ``timeout`` (s, 0.5), ``retries`` (2),
        ``checksum`` (true), ``maxspeed`` (microsteps/s) and ``accel`` (microsteps/s^2),
        both optional and written to the device on open, ``latency_s`` (0) and ``trace``
        (a bus trace file): the model :class:`drivers.params.ZaberParams` checks them."""
        p = params_of("zaber-ascii", cfg, name, ZaberParams)      # types, bounds, defaults: drivers.params
        if p.port is None:
            raise ConfigurationError(name, "missing key 'port'", "port")
        device, axis = p.device, p.axis
        link_kw = dict(baudrate=p.baudrate, timeout=p.timeout, retries=p.retries,
                       checksum=p.checksum, latency_s=p.latency_s)
        profile = {k: v for k, v in (("maxspeed", p.maxspeed), ("accel", p.accel)) if v is not None}
        try:
            link = ZaberLink.shared(p.port, **link_kw, name=f"zaber@{p.port}",
                                    device=name, clock=clock)
        except (ConfigurationError, PortUnavailable) as exc:   # name the rig's device, not the port
            raise type(exc)(name, exc.message, exc.where) from None
        ax = None
        try:
            link.start_trace(p.trace, name)
            ax = cls(link, device, axis, name=name, clock=clock)     # holds its own use
            if profile:
                ax.set_profile(profile.get("maxspeed"), profile.get("accel"))
        except BaseException:
            if ax is not None:
                ax.close()          # it holds the link: stop and release it
            raise
        finally:
            link.release()          # the use shared() counted: the axis holds its own
        return ax

    def _req(self, command: str, *, retry: bool) -> Reply:
        if self._closed:
            raise DeviceDisconnected(self.name, "axis closed", command)
        return self.link.request(self.device, self.axis, command, retry=retry, who=self.name)

    def _check_motion(self, reply: Reply, command: str) -> None:
        if reply.flag.startswith("F") and reply.flag != "FD":
            what = FAULT_NAMES.get(reply.flag, "fault")
            raise DeviceFault(self.name, f"flag {reply.flag} ({what}): clear with clear_faults()", command)

    # -- Axis interface ------------------------------------------------------------
    def enable(self) -> None:
        """Energise the driver (``driver enable``)."""
        self._req("driver enable", retry=True)

    def disable(self) -> None:
        """Stop, then de-energise (``driver disable``)."""
        self._req("stop", retry=True)
        self._req("driver disable", retry=True)

    def home(self) -> None:
        """Start homing (``home``; never retried)."""
        self._target = None      # homing passes through positions before ending at 0
        reply = self._req("home", retry=False)
        self._check_motion(reply, "home")

    supports_speed = True
    MAX_SPEED = MAX_VELOCITY_DATA / VELOCITY_DATA_PER_USTEP_S    # microsteps/s

    @staticmethod
    def speed_data(speed: float) -> int:
        """The velocity data (microsteps/s x 1.6384, whole) of a speed in microsteps/s."""
        return round(speed * VELOCITY_DATA_PER_USTEP_S)

    def _speed_data(self, speed) -> int:
        v = check_speed(self.name, speed, self.MAX_SPEED, "move abs")
        data = self.speed_data(v)
        if data < 1:
            raise ConfigurationError(self.name, f"speed {v:g} microsteps/s is below the device's "
                                     f"resolution ({1 / VELOCITY_DATA_PER_USTEP_S:g} microsteps/s)", "move abs")
        return data

    def quantize_speed(self, speed: float) -> float:
        """The speed the device runs for ``speed``: whole velocity data (1/1.6384 microsteps/s)."""
        return self._speed_data(speed) / VELOCITY_DATA_PER_USTEP_S

    def move_to(self, steps: int, speed: float | None = None) -> None:
        """Start an absolute move to ``steps`` microsteps (``move abs``; safe to retry), at
        ``speed`` microsteps/s with ``move abs N V`` (velocity data V; maxspeed untouched,
        so a move without a speed runs at maxspeed again): one request either way. The
        command form is zaber-motion's (``move_absolute(velocity=...)``, firmware 7.25 on);
        a device that re-targets a moving axis takes the new target and speed at once."""
        if isinstance(steps, bool) or int(steps) != steps:
            raise ConfigurationError(self.name, f"target must be an integer step count, got {steps!r}", "move abs")
        steps = int(steps)
        command = f"move abs {steps}" if speed is None else f"move abs {steps} {self._speed_data(speed)}"
        self._target = None
        reply = self._req(command, retry=True)
        self._check_motion(reply, command)
        self._target = steps     # known only once the device accepted it

    def move_by(self, steps: int) -> None:
        """Start a relative move (``move rel``; never retried)."""
        self._target = None
        reply = self._req(f"move rel {int(steps)}", retry=False)
        self._check_motion(reply, "move rel")

    def stop(self) -> None:
        """Decelerate to a stop (``stop``)."""
        self._target = None
        self._req("stop", retry=True)

    def estop(self) -> None:
        """Emergency stop (``estop``)."""
        self._target = None
        self._req("estop", retry=True)

    def status(self) -> AxisStatus:
        """``get pos`` (one exchange); plus ``warnings`` when the top flag may hide others."""
        if self._closed:        # _req, inlined (the polling path)
            raise DeviceDisconnected(self.name, "axis closed", "get pos")
        link = self.link
        lock = link.lock        # link.request(..., retry=True), its first attempt inlined (public:
                                # send_once, request_again)
        lock.acquire()          # (not "with": see ZaberLink.axis_statuses)
        try:
            try:
                reply = link.send_once(self.device, self.axis, "get pos", self.name)
            except (DeviceTimeout, ProtocolError) as exc:
                reply = link.request_again(self.device, self.axis, "get pos", True, self.name, None, exc)
            if not reply.ok:
                reply = link.request_again(self.device, self.axis, "get pos", True, self.name, reply, None)
        finally:
            lock.release()
        return self.status_of(reply, self.clock.now())

    def status_of(self, reply: Reply, t: float) -> AxisStatus:
        """The AxisStatus an OK ``get pos`` reply of this axis shows, read at ``t`` (one more
        exchange, ``warnings``, when its top flag may hide others)."""
        try:
            position = int(reply.data)
            if not _POS_MIN <= position < _POS_LIMIT:   # see _position
                raise ValueError(position)
        except ValueError:
            raise ProtocolError(self.name, f"position {reply.data[:40]!r} is not a 64-bit integer",
                                "get pos") from None
        if reply.flag == "--":              # nothing to report: the usual reply
            return _tuple_new(AxisStatus, (position, reply.busy, True, True, None, t))   # make_status
        flags = [reply.flag]
        if reply.flag[0] in "FW" and reply.flag != "WR":
            flags = self.warnings()
        fault = next((FAULT_NAMES.get(f, f"flag {f}") for f in flags if f.startswith("F") and f != "FD"), None)
        return AxisStatus(position, reply.busy, "FD" not in flags, "WR" not in flags, fault, t)

    # -- extras ----------------------------------------------------------------------
    def warnings(self) -> list[str]:
        """Every warning flag of this axis (``warnings``)."""
        return self._parse_warnings(self._req("warnings", retry=True), "warnings")

    def clear_faults(self) -> list[str]:
        """Clear the latched flags (``warnings clear``); returns those that were set."""
        return self._parse_warnings(self._req("warnings clear", retry=True), "warnings clear")

    def _parse_warnings(self, reply: Reply, command: str) -> list[str]:
        values = reply.values
        try:
            count = int(values[0])
        except (IndexError, ValueError):
            raise ProtocolError(self.name, f"malformed warnings {reply.data!r}", command) from None
        flags = values[1:]
        if count != len(flags):
            raise ProtocolError(self.name, f"warnings count {count} but {len(flags)} flags", command)
        return flags

    def get(self, *settings: str) -> list[int]:
        """Read several integer settings in one request (``get a b c``)."""
        command = "get " + " ".join(settings)
        reply = self._req(command, retry=True)
        try:
            values = [int(v) for v in reply.values]
        except ValueError:
            raise ProtocolError(self.name, f"non-integer setting in {reply.data!r}", command) from None
        if len(values) != len(settings):
            raise ProtocolError(self.name, f"{len(settings)} settings asked, {len(values)} returned", command)
        return values

    def set_profile(self, maxspeed: float | None = None, accel: float | None = None) -> None:
        """Write the speed limit (microsteps/s) and acceleration (microsteps/s^2)."""
        if maxspeed is not None:
            if not maxspeed > 0:
                raise ConfigurationError(self.name, f"maxspeed must be > 0, got {maxspeed!r}", "maxspeed")
            self._req(f"set maxspeed {round(maxspeed * VELOCITY_DATA_PER_USTEP_S)}", retry=True)
        if accel is not None:
            if not accel > 0:
                raise ConfigurationError(self.name, f"accel must be > 0, got {accel!r}", "accel")
            self._req(f"set accel {max(1, round(accel * ACCEL_DATA_PER_USTEP_S2))}", retry=True)

    def profile(self) -> tuple[float, float]:
        """(maxspeed microsteps/s, accel microsteps/s^2) read back in one request."""
        speed, accel = self.get("maxspeed", "accel")
        return speed / VELOCITY_DATA_PER_USTEP_S, accel / ACCEL_DATA_PER_USTEP_S2

    def close(self) -> None:
        """Stop the motor (best effort if the port is gone), then release the port."""
        if self._closed:
            return
        try:
            self._req("stop", retry=True)
        except (DeviceTimeout, ProtocolError, DeviceDisconnected, DeviceFault):
            pass
        finally:
            self._closed = True
            if self._owns_link:
                self.link.release()
