"""A pyserial stand-in for driver tests: what ``write`` puts in ``pending`` is read back the
way the drivers read (``in_waiting``, then ``read(n)``); subclasses say what a write answers."""
from __future__ import annotations


class StubPort:
    timeout = 0.3
    pending = b""

    def answer(self, data: bytes) -> bytes:  # pragma: no cover - subclasses answer
        raise NotImplementedError

    def write(self, data):
        self.pending += self.answer(data)
        return len(data)

    @property
    def in_waiting(self):
        return len(self.pending)

    def read(self, n=1):
        out, self.pending = self.pending[:n], self.pending[n:]
        return out

    def reset_input_buffer(self):
        self.pending = b""

    def close(self):
        pass
