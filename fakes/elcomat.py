"""A Möller-Wedel ELCOMAT 3000 two-axis electronic autocollimator on a PTY, measuring the plant.

Written from the instrument's RS-232 remote-control format (Möller-Wedel Optical, ELCOMAT
3000 operating instructions, "RS 232 interface") as the public EPICS support of Diamond
Light Source (``dls-controls/elcomat3000``, ``ADElcomat``) and LNLS's ``Elcomat`` class
speak it; the manual's own text was not at hand. One-character commands, ended by CR
and/or LF:

=====  ==========================================  ===============================
 cmd   meaning                                     answer (ends with CR)
=====  ==========================================  ===============================
 ``a``  one absolute measurement                   ``4 003 <x> <y>``
 ``r``  one measurement relative to the set zero   ``2 103 <x> <y>``
 ``d``  device data                                ``8 <serial> <dd> <mm> <yyyy> <f>``
 ``s``  stop continuous output                     (nothing)
=====  ==========================================  ===============================

``<x>``, ``<y>`` are the two measured angles in arc seconds (``%.3f``); ``<f>`` is the
focal length in mm. The last digit of the three-digit status says which values are
valid: 1 = X, 2 = Y, 3 = both, 0 = none (no reflection or out of the measuring range);
its first digit is 1 for relative, 0 for absolute values. Continuous output (``A``,
``R``) is not emulated: those commands, like unknown ones, get no answer.

Geometry: X is the instrument's horizontal axis, mounted to see the E/W optical scan
angle; Y the vertical one, the N/S angle: ``x = ew``, ``y = ns`` of
``plant.truth()`` (rad) expressed in arcsec. ``range_arcsec`` (None = unlimited, a real
ELCOMAT 3000 measures +-1000 arcsec) marks angles beyond it invalid; the range is the
instrument's, so it applies to the absolute angle also in relative mode.

Fault injection (one FaultInjector, asked once per command that has an answer):
latency, no_answer, garble (the answer's text; this format has no checksum, so a
flipped digit can pass unseen), exception (answer with status "none valid"), disconnect.
"""
from __future__ import annotations

import math
import time

from fakes.faults import FaultInjector
from fakes.pty import PtyPort

ARCSEC = math.pi / 648000.0
FAULT_KINDS = ("latency", "no_answer", "garble", "exception", "disconnect")


class ElcomatEmulator(PtyPort):
    """ELCOMAT 3000 answering ``a``/``r``/``d``/``s`` with the plant's true line of sight."""

    name = "elcomat"

    def __init__(self, plant, faults: FaultInjector | None = None, seed: int = 0,
                 range_arcsec: float | None = None, serial_number: int = 1300,
                 focal_length_mm: int = 300, calibrated: tuple[int, int, int] = (12, 1, 2019)):
        super().__init__()
        self.plant = plant
        self.faults = faults or FaultInjector(device="elcomat", seed=seed)
        self.range_arcsec = range_arcsec
        self.serial_number = serial_number
        self.focal_length_mm = focal_length_mm
        self.calibrated = calibrated
        self.zero = (0.0, 0.0)        # relative-mode zero, arcsec (set on the instrument's keys)
        self.requests = 0

    def handle_line(self, line: bytes) -> None:
        cmd = line.strip()
        if cmd == b"s" or cmd not in (b"a", b"r", b"d"):
            return
        self.requests += 1
        decision = self.faults.decide(FAULT_KINDS)
        if "disconnect" in decision:
            self.disconnect()
            return
        if "no_answer" in decision:
            return
        if cmd == b"d":
            dd, mm, yyyy = self.calibrated
            text = f"8 {self.serial_number} {dd} {mm} {yyyy} {self.focal_length_mm}"
        else:
            ew, ns = self.plant.truth()
            x, y = ew / ARCSEC, ns / ARCSEC
            lim = self.range_arcsec      # the optics' range: absolute angles, whatever the zero
            valid = (1 if lim is None or abs(x) <= lim else 0) | (2 if lim is None or abs(y) <= lim else 0)
            relative = cmd == b"r"
            if relative:
                x, y = x - self.zero[0], y - self.zero[1]
            if "exception" in decision:
                valid = 0
            kind = 2 if relative else 4
            text = f"{kind} {1 if relative else 0}0{valid} {x:.3f} {y:.3f}"
        body = text.encode("ascii")
        if "latency" in decision:
            time.sleep(decision.latency_s)   # real time: the driver's timeout is under test
        if "garble" in decision:
            body = self.faults.garble(body)
        self.send(body + b"\r")
