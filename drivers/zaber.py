"""Zaber stepper axes over the Zaber ASCII protocol (pyserial).

Follows Zaber's *ASCII Protocol Manual* for firmware 7 (zaber.com/protocol-manual):
"Message Format" (commands ``/[device] [axis] [id] command [data][:CC]\\n``, replies
``@01 1 [id] OK IDLE -- 0\\r\\n``, message IDs, checksums), "Reply Flags" (``OK``/``RJ``
and the rejection reasons ``BADCOMMAND``, ``BADDATA``, ``BADAXIS``, ``DEVICEONLY``,
``DRIVERDISABLED``, ``AGAIN``...), "Warning Flags" (``FS`` stalled and stopped, ``FQ``
encoder error, ``FE`` limit error, ``FD`` driver disabled, ``WR`` no reference position,
``NI`` movement interrupted...) and "Physical Units" (velocity data = microsteps/s x
1.6384, acceleration data = microsteps/s^2 x 1.6384 / 10000); commands ``move abs``,
``home``, ``stop``, ``estop``, ``get`` (several settings in one request), ``set``,
``warnings [clear]``, ``driver enable|disable``.

Devices for: Zaber X-MCB1/X-MCB2 stepper controllers, X-series integrated stages and
rotary stages (X-RSW, X-RST) on firmware 7, RS-232 at 115 200 baud 8N1 by default.

Transport and safety rules:

* The port is opened with ``serial.serial_for_url`` so a device path, a PTY path,
  ``socket://host:port`` and ``loop://`` all work. Devices daisy-chained on one port
  share one :class:`ZaberLink` (``axis.link``), whose lock serialises requests.
* Every request carries a message ID (0..99, cycling) so a late reply to an earlier,
  timed-out request is recognised and discarded, never taken for the current answer;
  and an LRC checksum (``:CC``) when ``checksum`` is on. Replies that carry a checksum
  are verified, so garbled bytes raise :class:`ProtocolError` instead of becoming data
  (set the device's ``comm.checksum`` to 1 to have every reply checksummed).
* Retries (``retries``, default 2) only where repeating is harmless: queries (``get``,
  ``warnings``), ``stop``/``estop``, ``driver enable|disable``, ``set`` and ``move abs``
  (absolute: sending it twice ends at the same place). ``home`` and relative moves are
  never repeated after a lost or garbled reply: the device may already be moving.
  ``RJ AGAIN`` means "not executed, send again" and is retried for every command.
* Outcomes: no reply within ``timeout`` -> :class:`DeviceTimeout`; malformed reply or
  checksum mismatch -> :class:`ProtocolError`; ``RJ`` -> :class:`DeviceFault` naming the
  reason; a motion command whose reply carries a fault flag (``F*``) ->
  :class:`DeviceFault` naming the flag (``FS``: clear with :meth:`ZaberAxis.clear_faults`
  and re-home); port gone -> :class:`DeviceDisconnected`. ``close()`` stops the motor.
* Batching: ``get pos`` sent to axis 0 returns every axis of a controller in one reply,
  with the device-wide BUSY/IDLE and top flag. :meth:`ZaberLink.axis_statuses` uses one
  such request per device; it falls back to per-axis requests only when that reply is
  ambiguous (a flag that hides others, or the device BUSY).
  An axis short of the target this driver last sent it is moving; one at its target
  (it may be passing through it) or with no known target gets its own ``get pos``.
  The protocol also allows ``/0 get pos`` (all devices answer, one reply each); one
  request per device is used instead so that the number of replies is always known.
"""
from __future__ import annotations

import threading
import time
from typing import NamedTuple

import serial

from drivers.base import Axis, AxisStatus, note_retry
from drivers.clock import REAL_CLOCK
from drivers.config import cfg_bool, cfg_int, cfg_number, cfg_seconds
from drivers.errors import (ConfigurationError, DeviceDisconnected, DeviceFault, DeviceTimeout,
                            ProtocolError)
from drivers.serial_io import slack_s

VELOCITY_DATA_PER_USTEP_S = 1.6384
ACCEL_DATA_PER_USTEP_S2 = 1.6384 / 10000.0
FAULT_NAMES = {"FS": "stall", "FQ": "encoder", "FE": "limit", "FT": "twist", "FF": "system",
               "FB": "stream bounds", "FP": "path deviation", "FO": "overdrive", "FM": "motor",
               "FC": "current inrush", "FH": "hardware emergency stop", "FV": "overvoltage"}
REJECT_HINTS = {"BADCOMMAND": "command not understood", "BADDATA": "data out of range or malformed",
                "BADAXIS": "no such axis", "DEVICEONLY": "setting applies to the device, not an axis",
                "DRIVERDISABLED": "driver disabled (enable it first)", "AGAIN": "device busy, send again",
                "BADMESSAGEID": "bad message id"}


def lrc(body: bytes) -> int:
    """Zaber ASCII checksum of ``body``: two's complement of the 8-bit byte sum."""
    return (-sum(body)) & 0xFF




class Reply(NamedTuple):
    """One decoded reply message (a named tuple: immutable, and built in a fraction of a
    frozen dataclass's time, which mattered on the polling path)."""

    device: int
    axis: int
    msg_id: int | None
    ok: bool
    busy: bool
    flag: str
    data: str

    @property
    def values(self) -> list[str]:
        return self.data.split()


def parse_reply(line: bytes, device_name: str = "zaber", where: str | None = None) -> Reply | None:
    """Decode ``@dd a [id] OK|RJ BUSY|IDLE FLAG data[:CC]``; None for info/alert lines.

    Raises ProtocolError for a malformed line or a wrong checksum. (Works on the bytes and
    decodes the flag and data only: a non-ASCII byte anywhere else fails the same checks.)
    """
    line = line.strip(b"\r\n")
    if line[:1] != b"@":
        if not line or line[:1] in (b"#", b"!", b"/"):
            return None     # info / alert messages, or a command echoed by a half-duplex adapter
        raise ProtocolError(device_name, f"unexpected reply {line[:60]!r}", where)
    body = line[1:]
    if len(body) >= 3 and body[-3] == 0x3A:          # ":CC"
        body, cc = body[:-3], body[-2:]
        try:
            good = (sum(body) + int(cc, 16)) & 0xFF == 0
        except ValueError:
            good = False
        if not good:
            raise ProtocolError(device_name, f"checksum mismatch in reply {line[:60]!r}", where)
    tokens = body.split(b" ", 6)
    try:
        device, axis = int(tokens[0]), int(tokens[1])
        if tokens[2].isdigit():
            msg_id = int(tokens[2])
            flag_ok, status, flag, data = tokens[3], tokens[4], tokens[5], tokens[6]
        else:
            msg_id = None
            flag_ok, status, flag = tokens[2], tokens[3], tokens[4]
            data = b" ".join(tokens[5:])
        data = data.decode("ascii")
    except (UnicodeDecodeError, ValueError, IndexError):
        raise ProtocolError(device_name, f"malformed reply {line[:60]!r}", where) from None
    if flag_ok not in (b"OK", b"RJ") or status not in (b"BUSY", b"IDLE") or not data:
        raise ProtocolError(device_name, f"malformed reply {line[:60]!r}", where)
    text = _FLAG_TEXT.get(flag)     # a flag seen before has passed the check below
    if text is None:
        if len(flag) != 2 or not (flag == b"--" or flag.isalpha() and flag.isupper()):
            raise ProtocolError(device_name, f"malformed reply {line[:60]!r}", where)
        text = _FLAG_TEXT[flag] = flag.decode("ascii")   # "--" or two capitals: <= 677 entries
    # Reply(...) without the generated __new__'s Python frame: the same tuple subclass
    return _tuple_new(Reply, (device, axis, msg_id, flag_ok == b"OK", status == b"BUSY", text, data))


_FLAG_TEXT: dict[bytes, str] = {}     # reply flags as text, decoded once each
_tuple_new = tuple.__new__


_POS_LIMIT = 2**63
_POS_MIN = -_POS_LIMIT


def _position(text: str) -> int:
    """A position from a reply; ValueError unless a plain integer that fits 64 bits (a reply
    without checksum may carry any run of digits)."""
    v = int(text)
    if not _POS_MIN <= v < _POS_LIMIT:
        raise ValueError(text)
    return v


class ZaberLink:
    """One serial port carrying one or more daisy-chained Zaber devices."""

    _open: dict[str, "ZaberLink"] = {}
    _open_lock = threading.Lock()

    def __init__(self, url: str, *, baudrate: int = 115200, timeout: float = 0.5, retries: int = 2,
                 checksum: bool = True, name: str = "zaber", clock=None):
        if not timeout > 0:   # NaN too: a deadline of NaN never comes
            raise ConfigurationError(name, f"timeout must be > 0 s, got {timeout!r}", "timeout")
        if retries < 0:
            raise ConfigurationError(name, f"retries must be >= 0, got {retries!r}", "retries")
        self.url, self.name = url, name
        self.timeout, self.retries, self.checksum = float(timeout), int(retries), bool(checksum)
        self.clock = clock or REAL_CLOCK
        self.lock = threading.RLock()
        self._next_id = 0
        self._buf = bytearray()
        self._users = 0
        self._dead: str | None = None
        self.transactions = 0
        self._slack = slack_s(self.timeout)
        self._port_timeout = self.timeout     # the port's read timeout, as last set here
        self._requests: dict[tuple, list] = {}
        self._who: dict[int, str] = {}
        try:
            self._ser = serial.serial_for_url(url, baudrate=baudrate, bytesize=8, parity="N",
                                              stopbits=1, timeout=self.timeout, write_timeout=self.timeout)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise ConfigurationError(name, f"cannot open port {url!r}: {exc}", "port") from None

    @classmethod
    def shared(cls, url: str, **kw) -> "ZaberLink":
        """The open link on ``url``, created on first use (axes on one port share it)."""
        with cls._open_lock:
            link = cls._open.get(url)
            if link is None or link._ser is None:
                link = cls(url, **kw)
                cls._open[url] = link
                return link
        for key in ("timeout", "retries", "checksum"):
            if key in kw and kw[key] != getattr(link, key):
                raise ConfigurationError(kw.get("name", "zaber"), f"{key}={kw[key]!r} differs from "
                                         f"{getattr(link, key)!r} of the other axes on {url}", key)
        return link

    def acquire(self) -> None:
        """Count one more user (an axis); see :meth:`release`."""
        with ZaberLink._open_lock:
            self._users += 1

    def release(self) -> None:
        """Drop one user; the port closes with the last one."""
        with ZaberLink._open_lock:
            self._users -= 1
            if self._users <= 0:
                if ZaberLink._open.get(self.url) is self:
                    del ZaberLink._open[self.url]
                self.close()

    def close(self) -> None:
        """Close the port now."""
        with self.lock:
            if self._ser is not None:
                try:
                    self._ser.close()
                except (serial.SerialException, OSError):
                    pass
                self._ser = None

    # -- one request -------------------------------------------------------------
    def request(self, device: int, axis: int, command: str, *, retry: bool, who: str | None = None) -> Reply:
        """Send ``command`` to ``device``/``axis``, return its OK reply.

        ``retry``: the command is safe to repeat after a lost or garbled reply.
        """
        who = who or f"{self.name} {device}/{axis}"
        with self.lock:
            try:                # the first attempt, on its own: the polling path is this line
                reply = self._exchange(device, axis, command, who)
            except (DeviceTimeout, ProtocolError) as exc:
                reply, first = None, exc
            if reply is not None and reply.ok:
                return reply
            return self._request_again(device, axis, command, retry, who, reply, first if reply is None else None)

    def _request_again(self, device: int, axis: int, command: str, retry: bool, who: str,
                       reply: Reply | None, error: Exception | None) -> Reply:
        """The rest of :meth:`request` once its first attempt returned ``reply`` (not OK) or
        raised ``error`` (lock held): each outcome judged, and the request sent again while
        that is allowed."""
        attempts = 1 + self.retries
        attempt = 0
        while True:
            if error is not None:
                if not retry:
                    raise type(error)(error.device, error.message + " (not retried: the command may have run)",
                                      error.where) from None
                if attempt + 1 >= attempts:
                    raise error
                note_retry(self, error)
            elif not reply.ok:
                if reply.data != "AGAIN" or attempt + 1 >= attempts:
                    hint = REJECT_HINTS.get(reply.data, "rejected")
                    raise DeviceFault(who, f"rejected {reply.data}: {hint}", command)
                note_retry(self, f"{who} [{command}]: rejected AGAIN")  # not executed: safe to resend
            else:
                return reply
            attempt += 1
            try:
                reply, error = self._exchange(device, axis, command, who), None
            except (DeviceTimeout, ProtocolError) as exc:
                reply, error = None, exc

    def _exchange(self, device: int, axis: int, command: str, who: str) -> Reply:
        ser = self._ser
        if ser is None or self._dead:
            raise DeviceDisconnected(who, self._dead or "port closed", command)
        msg_id = self._next_id
        self._next_id = (msg_id + 1) % 100
        frames = self._requests.get((device, axis, command))
        if frames is None:
            frames = self._request_frames(device, axis, command)
        msg = frames[msg_id]    # this request with this message id, as sent before
        if msg is None:
            msg = frames[msg_id] = self._frame(device, axis, command, msg_id)
        self.transactions += 1
        try:
            ser.write(msg)
        except serial.SerialTimeoutException:
            # pyserial also says this when the write went out but the thread got the CPU back
            # only after write_timeout: a slow moment, not a lost port
            raise DeviceTimeout(who, f"write not done within {self.timeout:g} s", command) from None
        except (serial.SerialException, OSError) as exc:
            self._dead = f"port lost on write: {exc}"
            raise DeviceDisconnected(who, self._dead, command) from None
        deadline = time.monotonic() + self.timeout   # I/O timeout: real time by nature
        buf, slack = self._buf, self._slack
        while True:
            # the reading rule of drivers.serial_io (what is waiting, up to the deadline)
            i = buf.find(b"\n")
            while i < 0:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise DeviceTimeout(who, f"no reply within {self.timeout:g} s", command)
                try:
                    waiting = ser.in_waiting
                    if not waiting:     # block for the first byte, at most until about the deadline
                        t = self._port_timeout      # what ser.timeout is (only this link sets it)
                        if not remaining - slack <= t <= remaining + slack:
                            ser.timeout = remaining
                            self._port_timeout = remaining
                    buf += ser.read(waiting or 1)
                except (serial.SerialException, OSError) as exc:
                    self._dead = f"port lost: {exc}"
                    raise DeviceDisconnected(who, self._dead, command) from None
                i = buf.find(b"\n")
            line = bytes(buf[:i])
            del buf[:i + 1]
            try:
                reply = parse_reply(line, who, command)
            except ProtocolError:
                self._flush()  # the rest of a garbled burst would fail the next requests too
                raise
            if reply is None:
                continue
            if reply.msg_id != msg_id or reply.device != device or reply.axis != axis:
                continue        # a late reply to an earlier request: not ours
            return reply

    def _request_frames(self, device: int, axis: int, command: str) -> list:
        """The frames of one request, one slot per message id (filled as each id is first
        used), remembered: a poll sends the same few requests over and over. Bounded: a
        bench also sends many distinct ones once (each ``move abs`` target)."""
        if len(self._requests) >= 256:
            self._requests.clear()
        frames = self._requests[(device, axis, command)] = [None] * 100
        return frames

    def _frame(self, device: int, axis: int, command: str, msg_id: int) -> bytes:
        """``/dev axis id command[:CC]\\n`` (the checksum when ``checksum`` is on: fixed, like
        the rest of the link's settings, once it is open)."""
        body = f"{device} {axis} {msg_id} {command}".encode("ascii")
        return b"/%s:%02X\n" % (body, lrc(body)) if self.checksum else b"/%s\n" % body

    def _flush(self) -> None:
        self._buf.clear()
        try:
            self._ser.reset_input_buffer()
        except (serial.SerialException, OSError):
            pass  # a dead port shows itself on the next read or write

    # -- batching hook for drivers.base.axis_statuses -----------------------------
    def axis_statuses(self, axes) -> list[AxisStatus]:
        """Status of several axes on this port, one ``get pos`` per device where unambiguous."""
        lock = self.lock
        lock.acquire()          # not "with": acquire/release in try/finally cost half of it
        try:
            if len(axes) > 1:
                device = axes[0].device
                for ax in axes:
                    if ax.device != device:
                        break
                else:   # the usual case, every axis on one device: the polling path, in this
                    who = self._who.get(device)         # frame (one call less per poll)
                    if who is None:
                        who = self._who[device] = f"{self.name} {device}"
                    try:                    # request()'s first attempt, inlined (the polling path)
                        reply = self._exchange(device, 0, "get pos", who)
                    except (DeviceTimeout, ProtocolError) as exc:
                        reply = self._request_again(device, 0, "get pos", True, who, None, exc)
                    if not reply.ok:
                        reply = self._request_again(device, 0, "get pos", True, who, reply, None)
                    t = self.clock.now()
                    _, _, _, _, busy, flag, data = reply
                    values = data.split()
                    short = len(data) < 19      # every value under 19 characters: within 64 bits
                    clean = flag == "--" or flag[0] == "N"
                    idle = clean and not busy
                    out = []
                    for ax in axes:
                        try:
                            pos = int(values[ax.axis - 1])
                            if not (short or _POS_MIN <= pos < _POS_LIMIT):   # see _position
                                raise ValueError(pos)
                        except (IndexError, ValueError):
                            raise ProtocolError(ax.name, f"no position for axis {ax.axis} in "
                                                f"{data!r}", "get pos") from None
                        if idle:
                            out.append(_tuple_new(AxisStatus, (pos, False, True, True, None, t)))
                        elif clean and ax._target is not None and pos != ax._target:
                            # short of the target it was sent to: still on its way
                            out.append(_tuple_new(AxisStatus, (pos, True, True, True, None, t)))
                        else:                # at its target, or unknown: only its own reply can tell
                            out.append(ax.status())
                    return out
            if len(axes) == 1:
                return [axes[0].status()]
            by_id: dict[int, AxisStatus] = {}
            by_device: dict[int, list] = {}
            for ax in axes:
                by_device.setdefault(ax.device, []).append(ax)
            for group in by_device.values():    # each device's axes: the case above, or one axis
                for ax, st in zip(group, self.axis_statuses(group)):
                    by_id[id(ax)] = st
            return [by_id[id(ax)] for ax in axes]
        finally:
            lock.release()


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
        both optional and written to the device on open."""
        known = {"port", "device", "axis", "baudrate", "timeout", "retries", "checksum", "maxspeed",
                 "accel", "driver"}
        unknown = sorted(set(cfg) - known)
        if unknown:
            raise ConfigurationError(name, f"unknown key(s) {', '.join(unknown)}", unknown[0])
        if "port" not in cfg:
            raise ConfigurationError(name, "missing key 'port'", "port")
        device, axis = cfg_int(name, cfg, "device", 1, 1, 99), cfg_int(name, cfg, "axis", 1, 1, 9)
        link_kw = dict(baudrate=cfg_int(name, cfg, "baudrate", 115200, 300, 4_000_000),
                       timeout=cfg_seconds(name, cfg, "timeout", 0.5),
                       retries=cfg_int(name, cfg, "retries", 2, 0, 10),
                       checksum=cfg_bool(name, cfg, "checksum", True))
        profile = {k: cfg_number(name, cfg, k, None) for k in ("maxspeed", "accel") if k in cfg}
        try:
            link = ZaberLink.shared(str(cfg["port"]), **link_kw, name=f"zaber@{cfg['port']}", clock=clock)
        except ConfigurationError as exc:       # name the rig's device, not the port
            raise ConfigurationError(name, exc.message, exc.where) from None
        ax = None
        try:
            ax = cls(link, device, axis, name=name, clock=clock)
            if profile:
                ax.set_profile(profile.get("maxspeed"), profile.get("accel"))
        except BaseException:
            if ax is not None:
                ax.close()          # it holds the link: stop and release it
            elif link._users == 0:
                link.release()
            raise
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

    def move_to(self, steps: int) -> None:
        """Start an absolute move to ``steps`` microsteps (``move abs``; safe to retry)."""
        if isinstance(steps, bool) or int(steps) != steps:
            raise ConfigurationError(self.name, f"target must be an integer step count, got {steps!r}", "move abs")
        steps = int(steps)
        command = f"move abs {steps}"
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
        lock = link.lock        # link.request(..., retry=True), its first attempt inlined
        lock.acquire()          # (not "with": see ZaberLink.axis_statuses)
        try:
            try:
                reply = link._exchange(self.device, self.axis, "get pos", self.name)
            except (DeviceTimeout, ProtocolError) as exc:
                reply = link._request_again(self.device, self.axis, "get pos", True, self.name, None, exc)
            if not reply.ok:
                reply = link._request_again(self.device, self.axis, "get pos", True, self.name, reply, None)
        finally:
            lock.release()
        t = self.clock.now()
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
