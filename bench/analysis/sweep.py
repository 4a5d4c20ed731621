"""Errors along a continuous sweep: from a row's time-stamped samples to per-frame figures.

Every sample (the encoders at ``scan.sample_hz``; the truth sensor's stream at its own rate)
gives a line of sight: the encoder angles through the model (in the encoder frame, as
:func:`bench.analysis.compare.compare_frame` takes them), or the truth sensor's optical
angles. Against the row's ideal line, the constant-rate line of constant N/S angle
(:meth:`bench.scene.sweep.Row.ideal_ew` at the sample's time), it splits into

* **along-scan** (E/W optical angle minus the ideal line's, signed along the sweep: positive
  is ahead), and
* **cross-scan** (N/S optical angle minus the line's: what makes swaths misregister).

Per frame window ``[open, close]`` (the detector's integration):

* ``along_urad``: the along-scan error when the window opens (where the mirror was, against
  where it should have been), interpolated at ``open``;
* ``cross_urad``: the largest |cross-scan error| in the window;
* ``smear_urad``: the peak-to-peak deviation from the ideal line during the window, the
  diagonal of the along × cross peak-to-peak box.

Window figures use the samples inside the window and the values interpolated (linearly, in
time) at its ends; a window not bracketed by samples has none (None). A row's truth stream
is taken from its first window's open to its last one's close, where the axes are on the
line (:func:`row_truth`). µrad throughout.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from bench import model

URAD = 1e6


@dataclass(frozen=True)
class Track:
    """One source's samples along a row: times (rig clock, s) and deviations (µrad)."""

    t: np.ndarray
    along: np.ndarray
    cross: np.ndarray
    ew: np.ndarray          # optical angles (rad), as measured
    ns: np.ndarray

    @property
    def empty(self) -> bool:
        return self.t.size < 2


def encoder_track(row, t_row0: float, mirror, t, counts_ns, counts_ew, scales,
                  enc_minus_cmd=(0.0, 0.0), t_ns=None) -> Track:
    """The encoders' track at the E/W encoder's sampling times ``t``: counts through the rig's
    scales and the model (encoder frame). ``t_ns``: the N/S encoder's own sampling times
    (each device samples when its request reaches it): its counts are interpolated to ``t``."""
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return _track(row, t_row0, t, np.empty(0), np.empty(0))
    (z0, c0), (z1, c1) = scales.counts
    cn = np.asarray(counts_ns, dtype=float)
    if t_ns is not None and len(t_ns) == t.size and t.size > 1:
        cn = np.interp(t, np.asarray(t_ns, dtype=float), cn)
    beta = (cn - z0) / c0 - enc_minus_cmd[0]
    alpha = (np.asarray(counts_ew, dtype=float) - z1) / c1 - enc_minus_cmd[1]
    los = mirror.forward(beta, alpha).los
    ew, ns = model.scan_angles(los)
    return _track(row, t_row0, t, np.asarray(ew, float), np.asarray(ns, float))


def truth_track(row, t_row0: float, t, x, y) -> Track:
    """The truth sensor's track: its x, y are the optical ew, ns (rad)."""
    return _track(row, t_row0, np.asarray(t, float), np.asarray(x, float), np.asarray(y, float))


def row_truth(truth, t_open: float, t_close: float, enc: Track):
    """A row's truth stream ``(t, x, y)`` as its windows are judged on it: its samples from
    the first window's open to the last window's close, where the axes are on the row's line
    (before it the E/W ramps up, after it the N/S steps to the next line and the E/W runs
    down: interpolating across a sample out there would put that motion into the first or
    last window), and its value at each of the two times, carried from the stream's nearest
    sample inside by the encoders' motion in between (``enc``, the row's encoder track, which
    brackets both: the stream is slower). An end without encoder samples around it, or the
    stream without a sample inside, is left without that value (its window has no truth
    figures then)."""
    t, x, y = (np.asarray(a, dtype=float) for a in truth)
    keep = (t >= t_open) & (t <= t_close)
    t, x, y = t[keep], x[keep], y[keep]
    if t.size == 0 or enc.empty:
        return t, x, y

    def carried(t_to: float, i: int):
        if not (enc.t[0] <= min(t[i], t_to) and max(t[i], t_to) <= enc.t[-1]):
            return None
        dew = np.interp(t_to, enc.t, enc.ew) - np.interp(t[i], enc.t, enc.ew)
        dns = np.interp(t_to, enc.t, enc.ns) - np.interp(t[i], enc.t, enc.ns)
        return x[i] + dew, y[i] + dns

    head = carried(t_open, 0) if t[0] > t_open else None
    tail = carried(t_close, -1) if t[-1] < t_close else None
    if head is not None:
        t, x, y = np.insert(t, 0, t_open), np.insert(x, 0, head[0]), np.insert(y, 0, head[1])
    if tail is not None:
        t, x, y = np.append(t, t_close), np.append(x, tail[0]), np.append(y, tail[1])
    return t, x, y


def _track(row, t_row0, t, ew, ns) -> Track:
    ideal = row.ideal_ew(t - t_row0) if t.size else np.empty(0)
    along = (ew - ideal) * row.direction * URAD
    cross = (ns - row.ns) * URAD
    return Track(t, along, cross, ew, ns)


def window_figures(track: Track, t_open: float, t_close: float) -> dict | None:
    """``{"along_urad", "cross_urad", "smear_urad"}`` of one window, or None when the track
    does not bracket it."""
    if track.empty or t_open < track.t[0] or t_close > track.t[-1]:
        return None
    inside = (track.t > t_open) & (track.t < t_close)
    along = np.concatenate(([np.interp(t_open, track.t, track.along)], track.along[inside],
                            [np.interp(t_close, track.t, track.along)]))
    cross = np.concatenate(([np.interp(t_open, track.t, track.cross)], track.cross[inside],
                            [np.interp(t_close, track.t, track.cross)]))
    return {"along_urad": float(along[0]), "cross_urad": float(np.max(np.abs(cross))),
            "smear_urad": float(math.hypot(np.ptp(along), np.ptp(cross)))}


def interp_at(t_query: float, t, *columns):
    """Each column interpolated (linearly) at ``t_query``; None when ``t`` does not bracket it."""
    t = np.asarray(t, dtype=float)
    if t.size < 2 or not t[0] <= t_query <= t[-1]:
        return None
    return tuple(float(np.interp(t_query, t, np.asarray(c, dtype=float))) for c in columns)
