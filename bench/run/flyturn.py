"""A flying turnaround's N/S side (:mod:`bench.run.flyscan`): the samples while the E/W runs
down and the N/S steps to the next line, when the step is seen done, and the settle rule
judged on how the N/S holds the line before the row's start (where the E/W encoder puts the
E/W axis). The hold that leaves the rule its samples is :func:`bench.scene.sweep.flying_hold`.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from drivers.base import read_encoders


class TurnaroundCycle:
    """Mixed into :class:`bench.run.flyscan.SweepCycle` (state set up by the engine)."""

    scene: Any
    opt: Any
    scales: Any
    encoders: list
    truth: Any
    _baseline: tuple[float, float]
    _pending_truth: list

    def _dev(self, fn, *args):  # pragma: no cover - the engine's
        raise NotImplementedError

    def _sleep(self, dt: float) -> None:  # pragma: no cover
        raise NotImplementedError

    def _now(self) -> float:  # pragma: no cover
        raise NotImplementedError

    def _stop_now(self) -> None:  # pragma: no cover
        raise NotImplementedError

    @property
    def _streaming(self) -> bool:  # pragma: no cover - SweepCycle's
        raise NotImplementedError

    def _ns_steps(self, counts, i: int = 0) -> float:
        """The N/S axis's position in steps from its encoder (less the baseline after homing);
        ``i`` 1: the E/W axis's."""
        sc = self.scales
        spr, home = sc.steps[i]
        cps = sc.counts[i][1] / spr
        return (sc.count_angle(i, counts) - home) * spr - self._baseline[i] / cps

    def _line_dev(self, row, enc, last: int | None = None) -> np.ndarray:
        """The N/S encoder's deviation (counts) from the row's line where the E/W encoder
        says the E/W axis was at each N/S sample (interpolated between its own samples):
        how far the N/S is off the line it must hold, whatever the E/W's profile predicted.
        ``last``: only the last so many samples."""
        t_ew, cn, ce, t_ns = (np.asarray(x, dtype=float) for x in enc)
        if last is not None:
            t_ew, cn, ce, t_ns = t_ew[-last:], cn[-last:], ce[-last:], t_ns[-last:]
        cps = self.scales.counts[0][1] / self.scales.steps[0][0]
        ew = np.interp(t_ns, t_ew, ce) if t_ew.size > 1 else ce
        return np.array([(self._ns_steps(c) - row.beta_at_alpha(self._ns_steps(e, 1))) * cps
                         for c, e in zip(cn, ew)])

    def _ns_on_line(self, row, enc, t_row0: float, now: float) -> bool:
        """After a flying turnaround's N/S step, once the E/W has reversed: True once the N/S
        is seen on the line: its last two samples, a period apart, within half the lost-step
        threshold of it (the tolerance :meth:`_ns_arrived` takes for a standing target), or
        at the row's start whatever it reads (the settle check then flags the frame). Not
        "still" as a standing axis is: the line moves with the E/W, and the encoder rule's
        samples judge how well it is held."""
        if now >= t_row0:
            return True
        if len(enc[1]) < 2:
            return False
        dev = self._line_dev(row, enc, 2)
        return bool(np.all(np.abs(dev) <= 0.5 * self.scene.lost_steps.threshold_counts))

    def _settle_hold(self) -> float:
        """How long before a row's start a flying turnaround's N/S step must end
        (:func:`bench.scene.sweep.flying_hold`)."""
        from bench.scene.sweep import flying_hold

        return flying_hold(self.scene.settle, self.opt.stable_samples,
                           1.0 / float(self.scene.sample_hz))

    def _ns_arrived(self, target: int, readings, counts_ns, t_row0: float, now: float) -> bool:
        """After a flying turnaround's N/S step: True once the N/S encoder has stopped moving
        (two samples within the settle rule's counts, at least two steps' worth) near the
        target (within half the lost-step threshold: the gear's backlash is inside it), or
        at the row's start whatever it reads (the settle check then flags the frame)."""
        if now >= t_row0:
            return True
        if len(counts_ns) < 2:
            return False
        sc = self.scales
        off = abs((sc.count_angle(0, readings[0].counts) - sc.step_angle(0, target))
                  * sc.counts[0][1] - self._baseline[0])
        st = self.scene.settle
        still = max(float(getattr(st, "counts", 0) or 0), 2.0 * sc.counts[0][1] / sc.steps[0][0])
        return (abs(counts_ns[-1] - counts_ns[-2]) <= still
                and off <= 0.5 * self.scene.lost_steps.threshold_counts)

    def _sample_until(self, t_end: float, period: float, ns_target: int):
        """Encoder samples every ``period`` until ``t_end`` (a flying turnaround's wait):
        ``(t_ew, t_ns, counts_ns, counts_ew, t_arrived)``, the last the time the N/S step was
        seen done (None: not yet)."""
        te: list[float] = []
        tn: list[float] = []
        cn: list[int] = []
        ce: list[int] = []
        got: list = []
        self._pending_truth = got
        arrived = None
        while True:
            self._stop_now()
            rd = self._dev(read_encoders, self.encoders)
            te.append(rd[1].t)
            tn.append(rd[0].t)
            cn.append(int(rd[0].counts))
            ce.append(int(rd[1].counts))
            if arrived is None and self._ns_arrived(ns_target, rd, cn, math.inf, self._now()):
                arrived = self._now()
            if self._streaming:
                got.extend(self._dev(self.truth.read_stream))
            left = t_end - self._now()
            if left <= 0:
                return te, tn, cn, ce, arrived
            self._sleep(min(period, left))

    def _flying_settled(self, row, t_arrive, t_row0, prof, enc) -> str | None:
        """After a flying turnaround the N/S axis follows the line from the E/W's reversal,
        so the settle rule is judged on its tracking: the dwell from the step's end to the
        row's start, and for the encoder rule the N/S encoder's deviation from the line (where
        the E/W encoder puts the E/W axis: :meth:`_line_dev`) within ``counts`` over the last
        samples before the start. None when settled, else the settle_timeout event's text."""
        st = self.scene.settle
        if t_arrive is None or t_arrive + st.dwell_s > t_row0:
            return (f"row {row.row}: the N/S step (a flying turnaround) was not seen done "
                    f"(still on the line) {st.dwell_s:g} s before the row started; its first "
                    f"frame flagged")
        if st.kind != "encoder":
            return None
        t_ns = np.asarray(enc[3], dtype=float)
        sel = np.nonzero(t_ns <= t_row0)[0][-max(2, self.opt.stable_samples):]
        dev = self._line_dev(row, enc)[sel]
        if len(dev) >= 2 and max(dev) - min(dev) <= st.counts:
            return None
        seen = (f"{max(dev) - min(dev):.0f} counts over its last {len(dev)} samples"
                if len(dev) >= 2 else f"{len(dev)} sample")
        streamed = "; the N/S is streamed, so the rule also bounds its tracking" if row.streams_ns else ""
        return (f"row {row.row}: the N/S axis (a flying turnaround) did not hold the line "
                f"within {st.counts} counts before the row started ({seen}{streamed}); its "
                f"first frame flagged")
