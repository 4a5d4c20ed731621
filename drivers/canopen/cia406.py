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

    A reading's ``t`` is the rig-clock time the encoder sampled the position, not when the
    answer arrived. With ``feedback = "sync"`` the encoder latches its synchronous TPDO on
    receiving the SYNC (CiA 301 §7.2.2.2), so ``t`` is the SYNC's send time plus the link's
    ``latency_s`` and the SYNC frame's wire time (:attr:`CanLink.sync_to_sample_s`), the same
    for every node on that SYNC; with ``"sdo"`` it is when the upload's answer arrived less
    that answer frame's wire time (:meth:`upload_stamped`). Wire times: ``timebase.wire``.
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

    def _reading_from(self, data: bytes, t: float) -> EncoderReading:
        """The reading of a TPDO1's data, sampled at ``t`` (the SYNC's receipt)."""
        return EncoderReading(counts=self._counts(struct.unpack("<I", data)[0]), t=t)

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
            got, t = self.link.sync_stamped([self._cob], self._pdo_timeout, self._retries)
            return self._reading_from(got[self._cob], t)
        raw, t = self.upload_stamped(0x6004, 0)
        return EncoderReading(counts=self._counts(raw), t=t)
