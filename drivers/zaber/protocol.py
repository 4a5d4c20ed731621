"""The Zaber ASCII protocol's messages (firmware 7, zaber.com/protocol-manual "Message Format",
"Reply Flags", "Warning Flags", "Physical Units"): the checksum, reply decoding, and the names
of rejection reasons and fault flags. No I/O here: :mod:`drivers.zaber.link` sends and reads.
"""
from __future__ import annotations

from typing import NamedTuple

from drivers.errors import ProtocolError

VELOCITY_DATA_PER_USTEP_S = 1.6384
RESOLUTION = 64                                  # microsteps per full step, the default
MAX_VELOCITY_DATA = RESOLUTION * 16384           # maxspeed's bound ("Setting Reference")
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
        reply_data = data.decode("ascii")
    except (UnicodeDecodeError, ValueError, IndexError):
        raise ProtocolError(device_name, f"malformed reply {line[:60]!r}", where) from None
    if flag_ok not in (b"OK", b"RJ") or status not in (b"BUSY", b"IDLE") or not reply_data:
        raise ProtocolError(device_name, f"malformed reply {line[:60]!r}", where)
    text = _FLAG_TEXT.get(flag)     # a flag seen before has passed the check below
    if text is None:
        if len(flag) != 2 or not (flag == b"--" or flag.isalpha() and flag.isupper()):
            raise ProtocolError(device_name, f"malformed reply {line[:60]!r}", where)
        text = _FLAG_TEXT[flag] = flag.decode("ascii")   # "--" or two capitals: <= 677 entries
    # Reply(...) without the generated __new__'s Python frame: the same tuple subclass
    return _tuple_new(Reply, (device, axis, msg_id, flag_ok == b"OK", status == b"BUSY", text, reply_data))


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
