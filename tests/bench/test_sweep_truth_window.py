"""A row's truth stream as its windows are judged on it (bench.analysis.sweep.row_truth): its
samples on the row's line only, from the first window's open to the last window's close, with
the values at those two times carried from its nearest sample inside by the encoders' motion.
A truth sample taken while the E/W ramps up, or after the close while the N/S steps to the
next line, once put that motion into the row's first or last window (a smear of 88 µrad on
the shipped sector's last windows on the sim rig, where the encoders saw 20)."""
from __future__ import annotations

import numpy as np
import pytest

from bench.analysis import sweep as sw


def enc_track(t):
    """An encoder track moving at 0.35 rad/s E/W and 1e-4 rad/s N/S (its along/cross unused)."""
    t = np.asarray(t, float)
    ew, ns = 0.1 + 0.35 * t, 0.02 + 1e-4 * t
    return sw.Track(t, np.zeros_like(t), np.zeros_like(t), ew, ns)


def test_samples_off_the_line_are_dropped_and_the_ends_carried_by_the_encoders():
    enc = enc_track(np.arange(-0.1, 0.2, 0.02))
    t = np.array([-0.03, 0.01, 0.05, 0.09])
    x = 0.1 + 0.35 * t + np.array([5e-5, 1e-6, 2e-6, 0.0])    # the ramp's sample is off
    y = 0.02 + 1e-4 * t + np.array([0.0, 3e-6, 4e-6, 1e-3])   # the step's sample is off
    tt, xx, yy = sw.row_truth((t, x, y), 0.0, 0.06, enc)
    assert tt.tolist() == pytest.approx([0.0, 0.01, 0.05, 0.06])
    # the open carried back from the sample at 0.01, the close on from the one at 0.05
    assert xx[0] == pytest.approx(x[1] - 0.35 * 0.01, abs=1e-15)
    assert yy[0] == pytest.approx(y[1] - 1e-4 * 0.01, abs=1e-15)
    assert xx[-1] == pytest.approx(x[2] + 0.35 * 0.01, abs=1e-15)
    assert yy[-1] == pytest.approx(y[2] + 1e-4 * 0.01, abs=1e-15)
    assert xx[1:3].tolist() == x[1:3].tolist() and yy[1:3].tolist() == y[1:3].tolist()


def test_a_sample_at_an_end_is_kept_as_it_is():
    enc = enc_track(np.arange(-0.1, 0.2, 0.02))
    t = np.array([0.0, 0.04, 0.06])
    x, y = t * 2.0, t * 3.0
    tt, xx, yy = sw.row_truth((t, x, y), 0.0, 0.06, enc)
    assert tt.tolist() == t.tolist() and xx.tolist() == x.tolist() and yy.tolist() == y.tolist()


def test_an_end_the_encoders_do_not_bracket_and_a_stream_without_a_sample_inside():
    t = np.array([-0.03, 0.01, 0.05, 0.09])
    x = y = np.zeros(4)
    tt, _x, _y = sw.row_truth((t, x, y), 0.0, 0.06, enc_track([0.005, 0.1]))   # not the open
    assert tt.tolist() == pytest.approx([0.01, 0.05, 0.06])
    # so the first window has no truth figures, the last has
    track = sw.Track(tt, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
    assert sw.window_figures(track, 0.0, 0.02) is None
    assert sw.window_figures(track, 0.04, 0.06) is not None
    tt, _x, _y = sw.row_truth((np.array([-0.01, 0.07]), np.zeros(2), np.zeros(2)), 0.0, 0.06,
                              enc_track(np.arange(-0.1, 0.2, 0.02)))
    assert tt.size == 0
