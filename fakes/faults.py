"""Fault injection for the emulators, configurable per device.

Each emulator asks its :class:`FaultInjector` once per transaction (a request it is about
to answer, a PDO it is about to send) and applies what the decision says in the way its
protocol allows. Faults come from seeded probabilities (soak tests) or are armed for the
next N transactions (deterministic tests). Every injected fault is recorded in ``log``.

Kinds:
  latency      answer late by ``latency_s`` seconds (real time: it is the driver's timeout
               that is under test)
  no_answer    swallow the request, send nothing
  garble       corrupt the answer's bytes (flip bits, keep the length)
  bad_crc      answer with a wrong checksum / CRC (where the protocol has one)
  exception    Modbus exception response (code ``exception_code``), or a protocol error reply
  drop         drop a CAN frame (PDO or SDO response)
  emcy         send a CANopen EMCY message (error code ``emcy_code``)
  disconnect   close the link (socket / PTY) and refuse further traffic
  stall        the axis stalls: the plant stops it and flags a fault
"""
from __future__ import annotations

import random
import threading
from dataclasses import dataclass, field

KINDS = ("latency", "no_answer", "garble", "bad_crc", "exception", "drop", "emcy",
         "disconnect", "stall")


@dataclass
class Decision:
    """What to do to one transaction. Empty (falsy) when nothing is injected."""

    kinds: frozenset = frozenset()
    latency_s: float = 0.0
    exception_code: int = 4
    emcy_code: int = 0x8611  # following error, CiA 402

    def __bool__(self) -> bool:
        return bool(self.kinds)

    def __contains__(self, kind: str) -> bool:
        return kind in self.kinds

    def unanswered(self, cut) -> bool:
        """True when this transaction gets no answer: the link cut (``cut()`` is called) or
        the answer held back."""
        if "disconnect" in self.kinds:
            cut()
            return True
        return "no_answer" in self.kinds


@dataclass
class FaultRecord:
    seq: int
    kind: str
    device: str


@dataclass
class FaultInjector:
    """Per-device fault source. ``rates`` maps kind -> probability per transaction."""

    device: str = "device"
    seed: int = 0
    rates: dict = field(default_factory=dict)
    latency_s: float = 0.2
    exception_code: int = 4
    emcy_code: int = 0x8611

    def __post_init__(self):
        for kind, probability in self.rates.items():
            self._check_rate(kind, probability)
        self._rng = random.Random(self.seed)
        self._armed: dict[str, int] = {}
        self._lock = threading.Lock()
        self.seq = 0
        self.log: list[FaultRecord] = []

    def arm(self, kind: str, count: int = 1) -> None:
        """Inject ``kind`` into each of the next ``count`` transactions."""
        _check_kind(kind)
        with self._lock:
            self._armed[kind] = self._armed.get(kind, 0) + count

    def set_rate(self, kind: str, probability: float) -> None:
        """Inject ``kind`` into each transaction with ``probability`` (0..1)."""
        self._check_rate(kind, probability)
        with self._lock:
            self.rates[kind] = probability

    def _check_rate(self, kind: str, probability: float) -> None:
        _check_kind(kind)
        if not 0.0 <= probability <= 1.0:
            raise ValueError(f"{self.device}: fault rate for {kind} must be in [0, 1], got {probability}")

    def clear(self) -> None:
        with self._lock:
            self._armed.clear()
            self.rates = {}

    def decide(self, allowed: tuple[str, ...] = KINDS) -> Decision:
        """Decide the faults of the next transaction, among the kinds this emulator supports."""
        with self._lock:
            self.seq += 1
            kinds = set()
            for kind in allowed:
                n = self._armed.get(kind, 0)
                if n > 0:
                    self._armed[kind] = n - 1
                    kinds.add(kind)
                    continue
                p = self.rates.get(kind, 0.0)
                if p > 0.0 and self._rng.random() < p:
                    kinds.add(kind)
            for kind in sorted(kinds):
                self.log.append(FaultRecord(self.seq, kind, self.device))
            return Decision(frozenset(kinds), self.latency_s, self.exception_code, self.emcy_code)

    def garble(self, data: bytes) -> bytes:
        """Flip one to three bits of ``data`` (same length), deterministically from the seed."""
        if not data:
            return data
        buf = bytearray(data)
        with self._lock:
            for _ in range(self._rng.randint(1, 3)):
                i = self._rng.randrange(len(buf))
                buf[i] ^= 1 << self._rng.randrange(8)
        return bytes(buf)

    @property
    def injected(self) -> int:
        return len(self.log)


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise ValueError(f"unknown fault kind {kind!r}; expected one of {', '.join(KINDS)}")
