"""The duration estimate of a plan from the rig's dynamics.

Duration estimate (step-stare), frame by frame as the engine runs it on the rig's clock
(``Pacing``: the ``EngineOptions`` fields that set the pace):

* move: each leg (the overshoot leg, then the target) is a rest-to-rest trapezoid per axis
  (``max_speed_steps_s``, ``accel_steps_s2``); the engine, which counts each profile from
  when its command was answered, sleeps until the later profile should have ended
  (``predict_margin`` 1: plus ``ARRIVAL_GUARD_S``) and polls once, so it sees the leg done
  when that poll is answered (with ``predict_margin`` m < 1: ``m T + poll_s * ceil((1 - m) T
  / poll_s)``); the drive itself starts when it acts on the command
  (:meth:`BusCost.move_starts`), which is when the mirror's ring starts too;
* bus: every transaction the engine makes costs its wire time and its link's latency
  (:mod:`bench.scene.buscost`). ``bus_s``: the move commands and the status poll of each
  leg, the frame's reading (one encoder read: on arrival, after the dwell, or the settle
  sample that meets the rule), the truth reading (after a dwell begun within the encoders'
  read, each on its own line: :meth:`BusCost.paired_read`, until the later ends);
  ``settle_bus_s``: the encoder reads of the
  settle samples before the frame's reading, a part of ``settle_s`` (counted once:
  ``slew_s + settle_s + bus_s + overhead_s`` is the scan);
* settle: from arrival until the frame's reading begins. ``kind = "dwell"``: ``dwell_s``;
* settle, ``kind = "encoder"``: the expected first-passage time of the engine's rule
  (after ``dwell_s``, a sample every ``sample_s`` start to start, back to back when a read
  takes longer; settled at ``stable_samples`` consecutive samples of both axes within
  ``counts``; given up at the first sample at or after ``timeout_s``), each encoder's
  position taken when its device acts on the read (:meth:`BusCost.encoder_sample_at`: on a
  lightly damped ring a fraction of a millisecond moves the phase the samples see, and with
  it the settle), on the modelled encoder signal: the mirror resonance of each axis
  (``resonance_hz``, ``damping_ratio``) driven by the shaft's acceleration through every
  planned leg and carried over from frame to frame, starting from the ring the homing leaves
  (its final approach: ``home_approach_steps`` at ``home_speed_steps_s``, seen done at a poll
  up to ``poll_s`` later), in encoder counts (``counts_per_rev``), plus Gaussian reading
  noise (``noise_counts`` RMS) rounded to whole counts. The noise decides on which sample a
  window first fits, which shifts the ringing's phase at the next frame: the model runs
  ``SETTLE_PATHS`` noise realisations through the whole plan (a fixed draw: the estimate is
  reproducible) and takes their mean; their spread is ``settle_sd_s``, what one run may
  differ by (and a ``timeout_s`` on the sample grid is a float tie in the engine, which may
  take one sample more per timed-out frame). A rig's ``settle_estimate_s``, when given,
  overrides the model with that time per encoder settle (clamped to [dwell_s, timeout_s]);
* overhead: ``frame_overhead_s`` per frame, the rig clock spent in driver transactions
  (default 0 on a simulated clock, which does not move while a driver talks to an emulator;
  5 ms on a real one, a guess until the rig says).

Continuous sweeps (``pattern = "sweep"``) are estimated by
:func:`bench.scene.sweep_estimate.estimate_sweep`, which calls this model for their standing
parts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bench.scene.buscost import BusCost
from bench.scene.config import RigConfig, Scene
from bench.scene.motion import APPROACH_SIGN, approach_points, move_phases, overshoot_steps

# the engine polls this long after the predicted end of a profile (bench.run.motion): a
# drive's segment times are sums of its phases, which can end a few ULPs after the closed form
ARRIVAL_GUARD_S = 1e-6
SETTLE_PATHS = 256  # noise realisations the encoder-settle model averages (its mean to ~sd/16)



@dataclass(frozen=True)
class Pacing:
    """How the engine paces a frame on the rig's clock (the fields of ``EngineOptions`` the
    estimate needs): status polls every ``poll_s`` after sleeping ``predict_margin`` of the
    predicted profile (if ``predict_moves``); encoder samples every ``sample_s``, settled at
    ``stable_samples`` consecutive samples within the rule's counts."""

    poll_s: float = 0.002
    predict_moves: bool = True
    predict_margin: float = 1.0
    sample_s: float = 0.002
    stable_samples: int = 3

    @classmethod
    def of(cls, options=None) -> "Pacing":
        """The pacing of ``options`` (an ``EngineOptions``; None: the engine's defaults, which
        are this class's: tests/bench/test_estimate.py keeps the two equal)."""
        if options is None:
            return cls()
        return cls(options.poll_s, options.predict_moves, options.predict_margin,
                   options.sample_s, options.stable_samples)

    def arrival(self, t_move: float) -> float:
        """When the engine sees a move of ``t_move`` s done: the first status poll at or
        after the profile's end (polls start after the predicted sleep)."""
        if t_move <= 0.0:
            return 0.0
        if self.predict_moves and self.predict_margin >= 1.0:
            return t_move + ARRIVAL_GUARD_S
        t0 = self.predict_margin * t_move if self.predict_moves else 0.0
        return t0 + self.poll_s * max(0.0, math.ceil((t_move - t0) / self.poll_s - 1e-9))


class _Resonance:
    """The mirror resonance of one axis (rig keys ``resonance_hz``, ``damping_ratio``) in
    ``paths`` realisations at once: deflection theta'' + 2 zeta w theta' + w^2 theta = -a(t),
    ``a`` the shaft's angular acceleration (motor steps/s^2 over steps per rad), solved in
    closed form for piecewise constant ``a`` (the phases of a trapezoidal profile)."""

    def __init__(self, axis, encoder, paths: int):
        self.w = 2.0 * math.pi * axis.resonance_hz
        self.sigma = axis.damping_ratio * self.w
        self.wd = self.w * math.sqrt(1.0 - axis.damping_ratio ** 2)
        self.steps_per_rad = axis.steps_per_rad
        self.counts_per_rad = encoder.counts_per_rad
        self.noise = encoder.noise_counts
        self.th = np.zeros(paths)   # deflection, rad (at rest after homing)
        self.om = np.zeros(paths)   # its rate, rad/s

    def run(self, accel_steps: float, h) -> None:
        """Advance by ``h`` s (scalar, or one per path) at a constant motor acceleration."""
        h = np.asarray(h, dtype=float)
        if not np.any(h > 0.0):
            return
        eq = -accel_steps / self.steps_per_rad / (self.w * self.w)
        x0, v0 = self.th - eq, self.om
        e, c, s = np.exp(-self.sigma * h), np.cos(self.wd * h), np.sin(self.wd * h)
        self.th = eq + e * (x0 * c + (v0 + self.sigma * x0) / self.wd * s)
        self.om = e * (v0 * c - (self.w * self.w * x0 + self.sigma * v0) / self.wd * s)

    def counts(self, t, rng):
        """Encoder readings (counts, relative to the standing shaft) at times ``t`` (s, a row)
        of free decay from now, one row per path: deflection + Gaussian noise of the rig's
        ``noise_counts`` RMS, rounded to whole counts from a random sub-count offset."""
        t = np.asarray(t, dtype=float)[None, :]
        x0, v0 = self.th[:, None], self.om[:, None]
        c = self.counts_per_rad * np.exp(-self.sigma * t) * (
            x0 * np.cos(self.wd * t) + (v0 + self.sigma * x0) / self.wd * np.sin(self.wd * t))
        c = c + rng.uniform(0.0, 1.0, (c.shape[0], 1))
        if self.noise:
            c = c + rng.normal(0.0, self.noise, c.shape)
        return np.floor(c + 0.5)


def _legs_time(legs, rig: RigConfig, res, pace: Pacing, costs) -> tuple[float, float]:
    """Run the move legs (each a (d_ns, d_ew) in steps) through the resonators; returns (the
    time until the engine sees the last leg done, the bus time in it). ``costs``: per leg,
    (the seconds of each axis's move command in the engine's order, of the status poll, and
    when each drive starts its profile after the first command began)."""
    seen = bus = 0.0
    for leg, (cmds, poll, starts) in zip(legs, costs):
        phases = [move_phases(d, rig.axes[r].max_speed, rig.axes[r].accel)
                  for r, d in zip(("ns", "ew"), leg)]
        durs = [sum(p[0] for p in ph) for ph in phases]
        # when each axis's command was answered (CANopen: one batch for both)
        offs = list(np.cumsum(cmds)) if len(cmds) == len(durs) else [float(sum(cmds))] * len(durs)
        if pace.predict_moves and pace.predict_margin >= 1.0:
            end = max(o + d for o, d in zip(offs, durs)) + ARRIVAL_GUARD_S if any(durs) else offs[-1]
            t_seen = max(end, offs[-1]) + poll
        else:
            t_seen = offs[-1] + pace.arrival(max(durs)) + poll
        if res is not None:
            for ph, r, o in zip(phases, res, starts):
                r.run(0.0, o)
                for dur, a in ph:
                    r.run(a, dur)
                r.run(0.0, t_seen - o - sum(p[0] for p in ph))
        seen += t_seen
        bus += float(sum(cmds)) + poll
    return seen, bus


def _encoder_settle(res, settle, pace: Pacing, rng, read_s: float = 0.0, at=None):
    """Per path: time (s) from arrival until the read that meets the encoder rule (or times
    it out) is answered, and whether the rule was met. Samples as the engine takes them: after
    ``dwell_s``, one read of both encoders (``read_s`` of bus time, each encoder's position
    taken ``at[i]`` s into it, :meth:`BusCost.encoder_sample_at`; None: half way), the next
    one ``sample_s`` after the last one began (or as soon as it is answered when the read
    takes longer), and so on; settled at ``stable_samples`` (at least 2) consecutive samples
    of both axes within ``counts``; given up at the first sample ending at or after
    ``timeout_s``."""
    at = [0.5 * read_s] * len(res) if at is None else at
    k = max(2, pace.stable_samples)
    period = max(pace.sample_s, read_s)
    paths = len(res[0].th)
    t_out = np.full(paths, np.nan)
    ok_out = np.zeros(paths, dtype=bool)
    n_max = max(k, int(math.ceil((settle.timeout_s - settle.dwell_s - read_s) / period - 1e-9)) + 1)
    tail = [np.zeros((paths, 0)) for _ in res]   # the last k-1 samples of the previous chunk
    j0, chunk = 0, 16                             # most settles end within a few samples
    while j0 < n_max:
        j = np.arange(j0, min(n_max, j0 + chunk))
        j0, chunk = j0 + len(j), 2 * chunk
        t = settle.dwell_s + period * j + read_s           # each sample's read answered
        ok = np.ones((paths, len(j)), dtype=bool)
        for i, r in enumerate(res):
            c = np.concatenate([tail[i], r.counts(t - read_s + at[i], rng)], axis=1)
            tail[i] = c[:, -(k - 1):]
            m = c.shape[1] - (k - 1)                     # windows ending at each new sample
            hi, lo = c[:, k - 1:].copy(), c[:, k - 1:].copy()
            for back in range(1, k):
                np.maximum(hi, c[:, k - 1 - back:k - 1 - back + m], out=hi)
                np.minimum(lo, c[:, k - 1 - back:k - 1 - back + m], out=lo)
            spread = hi - lo
            full = np.zeros((paths, len(j)), dtype=bool)
            full[:, len(j) - spread.shape[1]:] = spread <= settle.counts
            ok &= full
        ok &= j >= k - 1
        stop = ok | (t >= settle.timeout_s - 1e-12)[None, :]
        todo = np.isnan(t_out)
        hit = todo & stop.any(axis=1)
        first = np.argmax(stop, axis=1)
        t_out[hit] = t[first[hit]]
        ok_out[hit] = ok[hit, first[hit]]
        if not np.isnan(t_out).any():
            break
    t_out[np.isnan(t_out)] = settle.dwell_s + period * (n_max - 1) + read_s
    return t_out, ok_out


@dataclass(frozen=True)
class Estimate:
    """A plan's duration estimate, totals over its frames (s unless said)."""

    slew_s: float                 # moves (overshoot legs included), as the engine sees them
    settle_s: float               # expected settles, arrival to the frame's reading (mean)
    settle_sd_s: float            # spread (1 sd) of the settle total over encoder noise
    settle_range_s: tuple         # least and greatest settle total over the realisations
    overhead_s: float             # frame_overhead_s per frame
    approach_moves: int           # frames with an overshoot leg
    settle_timeouts: float        # frames expected to time out the settle rule
    bus_s: float = 0.0            # wire time and link latency of the frames' transactions
    settle_bus_s: float = 0.0     # that of the settle samples before each frame's reading
    #                               (mean): a part of settle_s, not of bus_s


class _NoBus:
    """Transactions that cost nothing: a rig clock that does not move while drivers talk."""

    def move_commands(self, targets) -> list[float]:
        return [0.0, 0.0]

    def status_poll(self, targets) -> float:
        return 0.0

    def move_starts(self, targets) -> tuple[float, float]:
        return (0.0, 0.0)

    def encoder_read(self) -> float:
        return 0.0

    def encoder_sample_at(self) -> tuple[float, float]:
        return (0.0, 0.0)

    def truth_read(self, ew: float, ns: float) -> float:
        return 0.0

    def paired_read(self, ew: float, ns: float) -> float:
        return 0.0


def estimate(frames, scene: Scene, rig: RigConfig, pace: Pacing, bus: bool = True) -> Estimate:
    """The estimate over the frames as the engine would run them (module docstring);
    ``bus`` False: as if every transaction took no time (a clock that does not move while
    drivers talk to emulators that do not charge the wire)."""
    sn = np.array([0] + [f.steps_ns for f in frames], dtype=float)  # start at home (step 0)
    se = np.array([0] + [f.steps_ew for f in frames], dtype=float)
    prev, tgt = np.column_stack([sn[:-1], se[:-1]]), np.column_stack([sn[1:], se[1:]])
    sign = APPROACH_SIGN[getattr(scene, "approach", "direct")]
    unknown = np.zeros(tgt.shape, dtype=bool)
    unknown[:1] = True  # after homing the engine does not know which side each axis came from
    via, need = approach_points(prev, tgt, sign, overshoot_steps(scene, rig) if sign else 0,
                                unknown)
    extra = need.any(axis=1)  # frames with an overshoot leg: there and back, two moves
    leg1, leg2 = via - prev, tgt - via
    st = scene.settle
    override = getattr(rig, "settle_estimate_s", None)
    model = st.kind == "encoder" and override is None
    res = rng = None
    if model:
        res = [_Resonance(rig.axes[r], rig.encoders[r], SETTLE_PATHS) for r in ("ns", "ew")]
        rng = np.random.default_rng(0)  # a fixed draw: the same plan gives the same estimate
        # the run starts after homing: the ring of its final approach (earlier legs have
        # decayed over it), seen done at some poll after the profile's end
        for role, r in zip(("ns", "ew"), res):
            ax = rig.axes[role]
            for dur, a in move_phases(ax.home_approach_steps, ax.home_speed, ax.accel):
                r.run(a, dur)
        seen = rng.uniform(0.0, pace.poll_s, SETTLE_PATHS)
        for r in res:
            r.run(0.0, seen)
    cost = BusCost(rig) if bus else _NoBus()
    enc_s = cost.encoder_read()
    enc_at = cost.encoder_sample_at() if model else None
    move_s = bus_s = 0.0
    settle_paths = np.zeros(SETTLE_PATHS if model else 1)
    settle_bus = np.zeros_like(settle_paths)
    timeouts = np.zeros_like(settle_paths)
    for i, fr in enumerate(frames):
        ends = [via[i], tgt[i]] if extra[i] else [tgt[i]]
        legs = [leg1[i], leg2[i]] if extra[i] else [leg1[i]]
        costs = [(cost.move_commands(e), cost.status_poll(e), cost.move_starts(e)) for e in ends]
        t_truth = cost.truth_read(fr.ew, fr.ns) if rig.truth is not None else 0.0
        if fr.settle and st.kind == "dwell" and rig.truth is not None:
            # a paired read: the truth reading begun while the encoders are read (BusCost)
            t_truth = cost.paired_read(fr.ew, fr.ns) - enc_s
        bus_s += t_truth
        t_legs, b_legs = _legs_time(legs, rig, res, pace, costs)
        move_s += t_legs - b_legs
        bus_s += b_legs
        if not fr.settle:
            bus_s += enc_s       # read on arrival
            if res is not None:
                for r in res:
                    r.run(0.0, enc_s + t_truth)
            continue
        # every frame's reading (after the dwell, or the sample that meets the encoder rule)
        # is one encoder read of bus_s; the settle runs from arrival until that read begins
        bus_s += enc_s
        if st.kind == "dwell":
            t = np.full_like(settle_paths, st.dwell_s)
        elif override is not None:
            t = np.full_like(settle_paths, min(st.timeout_s, max(st.dwell_s, override)))
        else:
            t, ok = _encoder_settle(res, st, pace, rng, enc_s, enc_at)
            timeouts += ~ok
            t = t - enc_s
            # the samples before the reading, one every max(sample_s, enc_s) after the dwell
            settle_bus += enc_s * np.round((t - st.dwell_s) / max(pace.sample_s, enc_s))
        settle_paths += t
        if res is not None:
            for r in res:
                r.run(0.0, t + enc_s + t_truth)
    return Estimate(float(move_s), float(settle_paths.mean()), float(settle_paths.std()),
                    (float(settle_paths.min()), float(settle_paths.max())),
                    len(frames) * rig.frame_overhead_s, int(extra.sum()), float(timeouts.mean()),
                    float(bus_s), float(settle_bus.mean()))
