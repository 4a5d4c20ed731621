"""Comparison: where the beam should go, where the encoders say it went, where the truth
sensor saw it go, and the statistics of the differences.

Three lines of sight per frame: the predicted one (the target ``ew``/``ns``), the one from
the encoder angles through the model, and the measured one from the truth sensor (its
``x`` = ew, ``y`` = ns, radians). Errors are in µrad; ground errors in km on the Earth's
mean sphere at the frame's Earth point (geostationary scenes only).

Frames. A gimbal model maps mechanical angles to a line of sight, and its index offsets say
where the angles count from. Commanded angles (steps through the rig's ``home_deg``) and
encoder angles (counts through the rig's ``zero_counts``) count from different zeros: the
home switch and the encoder zero are each off by their own amount. So each goes through the
gimbal in its own frame: two frames of one gimbal differ by their index offsets only, by the
encoder-minus-commanded angle. :func:`compare_frame` takes the commanded-frame ``mirror``
(the one the planner inverts) and that angle: the encoder angles less it, through
``mirror``, are the encoder angles through the encoder-frame gimbal
(:attr:`bench.scene.config.CalibrationFile.encoder_mirror`, the frame a calibration is fitted
in), with no second Mirror built per frame. Uncalibrated the angle is zero (the rig's zeros are taken at
their word); a calibration file records its run's mean
(:attr:`bench.scene.config.CalibrationFile.encoder_minus_commanded`).

Speed: the engine compares every frame as it is measured, so :func:`compare_frame` runs on
the model's scalar path (:mod:`bench.model.scalar`, plain floats: a few tens of µs a frame
where numpy's per-call cost on two-element arrays made it ~0.5 ms); the array path is kept
as :func:`compare_frame_array`, the reference it is tested equal to.
"""
from __future__ import annotations

import math
import collections.abc as _abc
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from bench import model
from bench.model import scalar as _scalar

URAD = 1e6
# WGS84 mean radius (IUGG R1 = (2a + b) / 3), metres: haversine on it is within 0.5 % of the
# geodesic at the ranges a pointing error spans.
EARTH_MEAN_RADIUS_M = 6_371_008.8

# What the "encoders vs target" curve of a report is, and why it can differ from the truth
# sensor's (for bench/report/page.py to print beside that curve).
ENCODER_CURVE_NOTE = (
    "Encoders vs target: where the encoders say the mirror pointed, i.e. the encoder angles "
    "through the scan's gimbal model (the calibrated one, with its index offsets in the "
    "encoder frame), against the target. It is the bench's own estimate of the pointing "
    "error, the one judged when the rig has no truth sensor. It differs from the truth "
    "sensor's curve by what the encoders cannot see: backlash or compliance between the "
    "encoders and the mirror (none when the encoders sit on the mirror shaft, as on the "
    "simulated rigs), mounting errors the model does not hold (an uncalibrated model, or a "
    "calibration from another setup), the model's fit residual, and the noise of both "
    "sensors. After a good calibration on the rig itself the two agree to a few µrad RMS; "
    "a larger gap means the model or the calibration does not fit the rig."
)


def los_from_angles(ew, ns) -> np.ndarray:
    """Unit lines of sight (..., 3) for optical scan angles ew, ns (rad), docs/architecture.md §3."""
    return model.los_from_scan_angles(ew, ns)


def haversine_km(lat1, lon1, lat2, lon2) -> np.ndarray:
    """Great-circle distance (km) on the mean Earth sphere; inputs in rad, any shape."""
    lat1, lon1, lat2, lon2 = (np.asarray(a, dtype=float) for a in (lat1, lon1, lat2, lon2))
    h = (np.sin((lat2 - lat1) / 2) ** 2
         + np.cos(lat1) * np.cos(lat2) * np.sin((lon2 - lon1) / 2) ** 2)
    return 2 * EARTH_MEAN_RADIUS_M / 1000.0 * np.arcsin(np.sqrt(np.clip(h, 0.0, 1.0)))


def earth_point(los, sub_lon: float, mounting=None):
    """(lat, lon) geodetic rad where lines of sight (..., 3) land; NaN where they miss.
    ``mounting``: the rig's 3x3 (rows: mirror vector -> east, north, nadir); None = default."""
    return model.earth_point(los, sub_lon, mounting)


def ground_error_km(los_a, los_b, sub_lon: float, mounting=None) -> np.ndarray:
    """Distance (km) between the Earth points of two lines of sight; NaN where one misses."""
    lat_a, lon_a = earth_point(np.asarray(los_a, dtype=float), sub_lon, mounting)
    lat_b, lon_b = earth_point(np.asarray(los_b, dtype=float), sub_lon, mounting)
    return haversine_km(lat_a, lon_a, lat_b, lon_b)


def compare_frame(mirror, *, target_ew: float, target_ns: float, cmd_beta: float,
                  cmd_alpha: float, enc_beta: float, enc_alpha: float,
                  truth: tuple[float, float] | None = None,
                  sub_lon: float | None = None, mounting=None,
                  encoder_minus_commanded: tuple[float, float] = (0.0, 0.0)) -> dict:
    """One frame's comparison as run-log frame columns (LOS components, errors in µrad,
    ground errors in km when ``sub_lon`` is given, on the Earth as placed by ``mounting``
    (the rig's 3x3; None = default), rotation error in µrad).

    ``mirror`` is the gimbal in the commanded frame; ``encoder_minus_commanded`` (rad, β
    and α) is where the encoder frame's zero lies in it: the encoder angles less it go
    through ``mirror``, which is the encoder angles through the same gimbal with its index
    offsets in the encoder frame (module docstring).

    Runs on the model's scalar path (:mod:`bench.model.scalar`: plain floats, no numpy per
    call) when every angle is a Python float or int or a numpy float64 and ``mirror`` a
    :class:`bench.model.Mirror`; otherwise on :func:`compare_frame_array`, the array path,
    which gives the same dict (same keys; values equal to the last bit on the default
    mounting, within a few ulps otherwise: tests/bench/test_compare_scalar.py)."""
    d_b, d_a = encoder_minus_commanded
    vals: tuple = (target_ew, target_ns, cmd_beta, cmd_alpha, enc_beta, enc_alpha, d_b, d_a)
    if truth is not None:
        vals += (truth[0], truth[1])
    if sub_lon is not None:
        vals += (sub_lon,)
    if type(mirror) is model.Mirror and _PLAIN.issuperset(map(type, vals)):
        return _compare_frame_scalar(
            mirror, float(target_ew), float(target_ns), float(cmd_beta), float(cmd_alpha),
            float(enc_beta), float(enc_alpha),
            None if truth is None else (float(truth[0]), float(truth[1])),
            None if sub_lon is None else float(sub_lon), mounting, float(d_b), float(d_a))
    return compare_frame_array(
        mirror, target_ew=target_ew, target_ns=target_ns, cmd_beta=cmd_beta, cmd_alpha=cmd_alpha,
        enc_beta=enc_beta, enc_alpha=enc_alpha, truth=truth, sub_lon=sub_lon, mounting=mounting,
        encoder_minus_commanded=encoder_minus_commanded)


# the types compare_frame takes its scalar path for (bool, numpy's float32 and integers, arrays
# ... go to the array path and its checks)
_PLAIN = frozenset((float, int, np.float64))


def _compare_frame_scalar(mirror, target_ew, target_ns, cmd_beta, cmd_alpha, enc_beta, enc_alpha,
                          truth, sub_lon, mounting, d_b, d_a) -> dict:
    """compare_frame on plain floats: the model's scalar path, value for value what
    compare_frame_array computes."""
    if sub_lon is not None:  # checked first, as the array path's earth_point would refuse them
        sub_lon = _scalar.check_sub_lon(sub_lon)
        rows = _scalar.mounting_rows(mounting)
    enc_los = _scalar._forward_los(mirror, enc_beta - d_b, enc_alpha - d_a)
    rot_enc = _scalar.rotation_of_los(enc_los)
    rot_cmd = _scalar.rotation_of_los(_scalar._forward_los(mirror, cmd_beta, cmd_alpha))
    pred = _scalar._los_from_scan_angles(target_ew, target_ns)
    tot, ew, ns = _scalar._pointing_error(enc_los, pred)
    out: dict[str, Any] = {
        "pred_los_x": pred[0], "pred_los_y": pred[1], "pred_los_z": pred[2],
        "enc_los_x": enc_los[0], "enc_los_y": enc_los[1], "enc_los_z": enc_los[2],
        "enc_err_urad": tot * URAD, "enc_err_ew_urad": ew * URAD, "enc_err_ns_urad": ns * URAD,
        # image rotation at the pose the encoders report vs at the pose we commanded
        "rotation_err_urad": _wrap(rot_enc - rot_cmd) * URAD,
    }
    if truth is not None:
        meas = _scalar._los_from_scan_angles(truth[0], truth[1])
        t_tot, t_ew, t_ns = _scalar._pointing_error(meas, pred)
        out.update({
            "truth_ew": truth[0], "truth_ns": truth[1],
            "meas_los_x": meas[0], "meas_los_y": meas[1], "meas_los_z": meas[2],
            "truth_err_urad": t_tot * URAD, "truth_err_ew_urad": t_ew * URAD,
            "truth_err_ns_urad": t_ns * URAD,
        })
    if sub_lon is not None:
        lat0, lon0 = _scalar._earth_point(pred, sub_lon, rows)
        lat, lon = _scalar._earth_point(enc_los, sub_lon, rows)
        out["enc_ground_km"] = _finite_or_none(_haversine_km_scalar(lat0, lon0, lat, lon))
        if truth is not None:
            lat, lon = _scalar._earth_point(meas, sub_lon, rows)
            out["truth_ground_km"] = _finite_or_none(_haversine_km_scalar(lat0, lon0, lat, lon))
    return out


_KM2 = 2 * EARTH_MEAN_RADIUS_M / 1000.0


def _haversine_km_scalar(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """haversine_km of one pair of points, in floats (same operations, same order)."""
    s1 = math.sin((lat2 - lat1) / 2)
    s2 = math.sin((lon2 - lon1) / 2)
    h = s1 * s1 + math.cos(lat1) * math.cos(lat2) * (s2 * s2)
    if h < 0.0:  # np.clip(h, 0, 1); NaN stays NaN
        h = 0.0
    elif h > 1.0:
        h = 1.0
    return _KM2 * math.asin(math.sqrt(h))


def compare_frame_array(mirror, *, target_ew: float, target_ns: float, cmd_beta: float,
                        cmd_alpha: float, enc_beta: float, enc_alpha: float,
                        truth: tuple[float, float] | None = None,
                        sub_lon: float | None = None, mounting=None,
                        encoder_minus_commanded: tuple[float, float] = (0.0, 0.0)) -> dict:
    """:func:`compare_frame` through the model's array path (numpy): the reference the
    scalar path is tested against, and the path for inputs that are not plain numbers."""
    d_b, d_a = encoder_minus_commanded
    # One vectorised call per model function for all the frame's lines of sight: the
    # engine does this per frame, and numpy's per-call cost dominates at this size.
    fw = mirror.forward(np.array([enc_beta - d_b, cmd_beta]), np.array([enc_alpha - d_a, cmd_alpha]))
    los = np.asarray(fw.los, dtype=float)
    rot = np.asarray(fw.rotation, dtype=float)
    if truth is not None:
        angles = los_from_angles(np.array([target_ew, truth[0]]), np.array([target_ns, truth[1]]))
        pred, meas = angles[0], angles[1]
        seen = np.stack([los[0], meas])
    else:
        pred, meas = los_from_angles(target_ew, target_ns), None
        seen = los[:1]
    enc_los = los[0]
    e = model.pointing_error(seen, pred[None, :])
    tot, ew, ns = (np.asarray(x, dtype=float) * URAD for x in (e.total, e.ew, e.ns))
    out: dict[str, Any] = {
        "pred_los_x": float(pred[0]), "pred_los_y": float(pred[1]), "pred_los_z": float(pred[2]),
        "enc_los_x": float(enc_los[0]), "enc_los_y": float(enc_los[1]), "enc_los_z": float(enc_los[2]),
        "enc_err_urad": float(tot[0]), "enc_err_ew_urad": float(ew[0]), "enc_err_ns_urad": float(ns[0]),
        # image rotation at the pose the encoders report vs at the pose we commanded
        "rotation_err_urad": _wrap(float(rot[0]) - float(rot[1])) * URAD,
    }
    if truth is not None:
        out.update({
            "truth_ew": float(truth[0]), "truth_ns": float(truth[1]),
            "meas_los_x": float(meas[0]), "meas_los_y": float(meas[1]), "meas_los_z": float(meas[2]),
            "truth_err_urad": float(tot[1]), "truth_err_ew_urad": float(ew[1]),
            "truth_err_ns_urad": float(ns[1]),
        })
    if sub_lon is not None:
        lat, lon = earth_point(np.concatenate([pred[None, :], seen]), sub_lon, mounting)
        km = haversine_km(lat[0], lon[0], lat[1:], lon[1:])
        out["enc_ground_km"] = _finite_or_none(km[0])
        if truth is not None:
            out["truth_ground_km"] = _finite_or_none(km[1])
    return out


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _finite_or_none(x) -> float | None:
    v = float(np.asarray(x))
    return v if math.isfinite(v) else None


# -- statistics --------------------------------------------------------------------------

def stats(values: Iterable[float | None], *, want: Sequence[str] = ("n", "max", "rms", "p9973")) -> dict:
    """Statistics of |values| (None/NaN dropped): any of n, max, rms, mean, p9973; only
    the ones asked for are computed. Empty input gives None for each statistic but n."""
    a = np.abs(np.array([v for v in values if v is not None], dtype=float))
    a = a[np.isfinite(a)]
    out: dict = {}
    for k in want:
        if k == "n":
            out["n"] = int(a.size)
        elif a.size == 0:
            out[k] = None
        elif k == "max":
            out[k] = float(a.max())
        elif k == "rms":
            out[k] = float(np.sqrt(np.mean(a * a)))
        elif k == "mean":
            out[k] = float(a.mean())
        elif k == "p9973":
            # 99.73rd percentile (3σ of a normal), as GOES-R INR metrics are reported
            out[k] = float(np.percentile(a, 99.73))
        else:
            raise ValueError(f"unknown statistic {k!r}; known: n, max, rms, mean, p9973")
    return out


def pointing_source(frames: Sequence[Mapping]) -> str:
    """Which error the verdict judges: 'truth' when any frame has a truth-sensor error, else
    'encoder' (the truth sensor sees what the encoders cannot: axis and mirror errors)."""
    return "truth" if any(f.get("truth_err_urad") is not None for f in frames) else "encoder"


def frame_times(frames: Sequence[Mapping]) -> list[float | None]:
    """Each frame's time (s, rig clock): move + settle + read, ``t_read - t_start``."""
    return [(f["t_read"] - f["t_start"]) if f.get("t_read") is not None and f.get("t_start") is not None
            else None for f in frames]


def frame_steps(frames: Sequence[Mapping], resumed: Sequence[float] = ()) -> list[bool]:
    """For each frame: True when it is a frame step (an image frame stepped to from the
    previous image frame), False for an approach slew (the first frame, to or from a space
    look, after a resume), which is not a frame step and is reported apart, as slew_s.

    ``resumed``: the wall times of the run's ``resumed`` events; the first frame logged after
    each is a slew (from wherever homing left the axes). Without them a resume is seen only
    where the rig clock restarted (a simulated clock does; a real one need not)."""
    after = set()
    walls = [f.get("wall_time") for f in frames]
    for w in resumed:
        k = next((i for i, fw in enumerate(walls) if fw is not None and fw > w), None)
        if k is not None:
            after.add(k)
    out = []
    for i, f in enumerate(frames):
        prev = frames[i - 1] if i else None
        approach = (prev is None or i in after or f.get("kind") != "image"
                    or prev.get("kind") != "image"
                    or (f.get("t_start") is not None and prev.get("t_read") is not None
                        and f["t_start"] < prev["t_read"]))
        out.append(not approach)
    return out


def frame_time_judged(frames: Sequence[Mapping], steps=None, times=None) -> list[bool]:
    """For each frame: True when its time counts in ``frame_time_s`` (what max_frame_time_s
    judges): the frame steps; a run with no frame steps at all (one stare) judges the frames
    it has."""
    steps = frame_steps(frames) if steps is None else steps
    times = frame_times(frames) if times is None else times
    if any(s and t is not None for s, t in zip(steps, times)):
        return list(steps)
    return [True] * len(frames)


# the frame columns summarize reads: all a run's summary needs from its logged frames
SUMMARY_COLUMNS = ("kind", "truth_err_urad", "truth_err_ew_urad", "truth_err_ns_urad",
                   "enc_err_urad", "enc_err_ew_urad", "enc_err_ns_urad", "rotation_err_urad",
                   "t_start", "t_read", "wall_time", "settle_ok", "truth_ground_km",
                   "enc_ground_km", "enc_along_urad", "enc_cross_urad", "enc_smear_urad",
                   "truth_along_urad", "truth_cross_urad", "truth_smear_urad")

# continuous sweeps: summary section -> the frame column's figure (``enc_`` / ``truth_`` prefix)
SWEEP_SECTIONS = {"cross_scan_urad": "cross_urad", "along_scan_urad": "along_urad",
                  "smear_urad": "smear_urad"}


def sweep_source(frames: Sequence[Mapping]) -> str:
    """Whose window figures a sweep is judged on: 'truth' when the truth sensor streamed along
    the rows (any frame has its figures), else 'encoder' -- not :func:`pointing_source`, which
    is 'truth' as soon as it read a step-stare frame (a space look) of a run whose truth sensor
    does not stream, and would leave the sweep figures without data."""
    return "truth" if any(f.get("truth_cross_urad") is not None for f in frames) else "encoder"


def sweep_figure(frame: Mapping, figure: str, src: str):
    """A sweep frame's window figure (``cross_urad``, ``along_urad``, ``smear_urad``) of the
    judged source: the truth sensor's when the run is judged on it, else the encoders'."""
    return frame.get(f"{'truth' if src == 'truth' else 'enc'}_{figure}")


class FrameColumns(_abc.Sequence):
    """Frames held column by column (``{column: values}``, all of one length), read as a
    sequence of mappings: what :func:`summarize` needs of a long run without a dict per row
    (a logged row of 41 columns is ~3.5 KB as a dict; a frame here is ~32 B a column)."""

    def __init__(self, columns: Mapping[str, Sequence]):
        self._cols = dict(columns)
        lengths = {len(v) for v in self._cols.values()}
        if len(lengths) > 1:
            raise ValueError(f"columns of different lengths: {sorted(lengths)}")
        self._n = lengths.pop() if lengths else 0

    @classmethod
    def from_log(cls, log, run_id: int, columns: Sequence[str] = SUMMARY_COLUMNS):
        """A run's frames from a :class:`bench.store.runlog.RunLog`, one column at a time (at most
        one column's rows are dicts at once)."""
        return cls({c: [r[c] for r in log.frames(run_id, [c])] for c in columns})

    def __len__(self) -> int:
        return self._n

    def __getitem__(self, i):
        if isinstance(i, slice):
            return FrameColumns({k: v[i] for k, v in self._cols.items()})
        if i < 0:
            i += self._n
        if not 0 <= i < self._n:
            raise IndexError(i)
        return _FrameRow(self._cols, i)


class _FrameRow(_abc.Mapping):
    """One frame of a :class:`FrameColumns`, a read-only mapping made when asked for."""

    __slots__ = ("_cols", "_i")

    def __init__(self, cols, i):
        self._cols, self._i = cols, i

    def __getitem__(self, k):
        return self._cols[k][self._i]

    def __iter__(self):
        return iter(self._cols)

    def __len__(self):
        return len(self._cols)


def summarize(frames: Sequence[Mapping], *, ground: bool = False,
              want: Sequence[str] = ("n", "max", "rms", "p9973"),
              resumed: Sequence[float] = ()) -> dict:
    """Per-run statistics of the logged frames: pointing error of the judged source, of the
    encoders (and the truth sensor), per component, rotation, frame time; ground when asked."""
    src = pointing_source(frames)
    col = "truth_err" if src == "truth" else "enc_err"
    out: dict = {"frames": len(frames), "source": src,
                 "pointing_urad": stats((f.get(f"{col}_urad") for f in frames), want=want),
                 "pointing_ew_urad": stats((f.get(f"{col}_ew_urad") for f in frames), want=want),
                 "pointing_ns_urad": stats((f.get(f"{col}_ns_urad") for f in frames), want=want),
                 "encoder_urad": stats((f.get("enc_err_urad") for f in frames), want=want),
                 "rotation_urad": stats((f.get("rotation_err_urad") for f in frames), want=want)}
    if src == "truth":
        out["truth_urad"] = out["pointing_urad"]
    times = frame_times(frames)
    steps = frame_steps(frames, resumed)
    judged = frame_time_judged(frames, steps, times)
    out["frame_time_s"] = stats((t for t, j in zip(times, judged) if j), want=("n", "max", "mean"))
    out["slew_s"] = stats((t for t, s in zip(times, steps) if not s), want=("n", "max", "mean"))
    out["settle_flagged"] = sum(1 for f in frames if f.get("settle_ok") == 0)
    # scan duration = sum of frame times (slew + settle + read): valid across a resume, where
    # the rig clock of the new process starts again
    done = [t for t in times if t is not None]
    out["scan_time_s"] = float(sum(done)) if done else None
    if any(f.get("enc_cross_urad") is not None or f.get("truth_cross_urad") is not None
           for f in frames):   # a continuous sweep: its window figures, judged source
        # the truth sensor's when it streamed along the rows; not merely because it read the
        # step-stare frames (space looks) of a run whose truth sensor does not stream
        ssrc = sweep_source(frames)
        out["sweep_source"] = ssrc
        for section, figure in SWEEP_SECTIONS.items():
            out[section] = stats((sweep_figure(f, figure, ssrc) for f in frames), want=want)
    if ground:
        gcol = "truth_ground_km" if src == "truth" else "enc_ground_km"
        out["ground_km"] = stats((f.get(gcol) for f in frames), want=("n", "max", "rms", "p9973"))
    return out
