"""CiA 406: an absolute rotary encoder (position value 0x6004, total measuring range 0x6002)."""
from __future__ import annotations

import struct

from drivers.base import Encoder, EncoderReading
from drivers.canopen.node import CIA406_EDS, _CanopenNode
from drivers.errors import DeviceFault


class Cia406Encoder(_CanopenNode, Encoder):
    """A CiA 406 absolute rotary encoder; counts signed about zero.

    Rig keys: the bus keys and ``node_id`` as for :class:`Cia402Axis`, ``eds``,
    ``sdo_timeout``, ``pdo_timeout``, ``retries``, ``feedback`` (``sync`` or ``sdo``).
    The position value 0x6004 (UNSIGNED32) wraps at the total measuring range 0x6002
    (0 = 2**32); values in its upper half are reported as negative counts.
    """

    PROFILE = 406
    DEFAULT_EDS = CIA406_EDS

    def __init__(self, cfg: dict, *, name: str = "cia406", clock=None):
        self._range = 1 << 32
        super().__init__(cfg, name=name, clock=clock)

    def _mapping(self) -> list[int]:
        return [0x60040020]

    def _configure(self) -> None:
        try:
            r = self.upload(0x6002, 0)
        except DeviceFault:
            r = 0  # object not present: the full UNSIGNED32 range
        self._range = r if r else 1 << 32

    def _counts(self, raw: int) -> int:
        v = raw % self._range
        return v - self._range if v >= self._range // 2 else v

    def _reading_from(self, data: bytes) -> EncoderReading:
        return EncoderReading(counts=self._counts(struct.unpack("<I", data)[0]), t=self.clock.now())

    def _check_emcy(self) -> None:
        """DeviceFault if the encoder sent an EMCY since the last reading (once per EMCY)."""
        if self.last_emcy is not None:
            code = self.last_emcy[0]
            self.last_emcy = None
            raise DeviceFault(self.name, f"encoder EMCY 0x{code:04X}", f"node {self.node_id} EMCY 0x{code:04X}")

    def read(self) -> EncoderReading:
        """Position value: one SYNC + TPDO1 (or one SDO upload of 0x6004)."""
        self._check_open(self._where(0x6004))
        self._check_emcy()
        if self._feedback == "sync":
            got = self.link.sync([self._cob], self._pdo_timeout, self._retries)
            return self._reading_from(got[self._cob])
        return EncoderReading(counts=self._counts(self.upload(0x6004, 0)), t=self.clock.now())
