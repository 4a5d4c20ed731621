"""CiA 406, the encoder side: an absolute multi-turn rotary encoder on one plant axis."""
from __future__ import annotations

from canopen.sdo import SdoAbortedError

from fakes.canopen.node import ABORT_RANGE, ENCODER_EDS, _Slave, _u


class Cia406Slave(_Slave):
    """A CiA 406 absolute multi-turn rotary encoder on one plant axis."""

    kind = "encoder"

    def __init__(self, network, node_id, plant, role, faults=None, eds=ENCODER_EDS):
        super().__init__(network, node_id, eds, plant, role, faults)
        self._offset = 0  # preset minus the raw value at the time of the preset
        self.store(0x6501, 0, int(self.axis.config.encoder_counts_per_rev))
        self.store(0x6001, 0, int(self.axis.config.encoder_counts_per_rev))

    def inject_stall(self) -> None:
        pass  # an encoder has no motor: "stall" does not apply

    def raise_emcy(self, code: int) -> None:
        self.store(0x6503, 0, 0x0001)  # alarm: position error
        self.store(0x1001, 0, 0x81 if code & 0xFF00 == 0xFF00 else 0x01)
        self.emcy(code)

    def _range(self) -> int:
        r = self.get_int(0x6002)
        return r if r else 1 << 32

    def _raw(self) -> int:
        counts = self.axis.encoder_counts()
        params = self.get_int(0x6000)
        if params & 0x0001:      # code sequence: counting direction reversed
            counts = -counts
        if params & 0x0004:      # scaling function: measuring units per revolution
            res = self.get_int(0x6501)
            counts = counts * self.get_int(0x6001) // res
        return counts

    def position_value(self) -> int:
        return (self._raw() + self._offset) % self._range()

    def _on_read(self, index, subindex, od):
        if index == 0x6004:
            return self.position_value()
        if index == 0x6509:
            return self._offset
        return None

    def _on_write(self, index, subindex, od, data):
        super()._on_write(index, subindex, od, data)
        if index == 0x6003:
            preset = _u("<I", data)
            if preset >= self._range():
                raise SdoAbortedError(ABORT_RANGE)
            self._offset = preset - self._raw()
        elif index == 0x6001 and _u("<I", data) == 0:
            raise SdoAbortedError(ABORT_RANGE)
