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
time) at its ends; a window not bracketed by samples has none (None). µrad throughout.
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
