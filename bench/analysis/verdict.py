"""Verdicts: a scene's acceptance criteria against a run's statistics -> pass/fail, with reasons.

A criterion left as None in the scene is not checked. A run that did not complete cannot
pass, whatever its statistics; neither can a criterion with no data to judge it on.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

# criterion attribute -> (summary section, statistic, label, unit)
CRITERIA = {
    "max_urad": ("pointing_urad", "max", "max pointing error", "µrad"),
    "rms_urad": ("pointing_urad", "rms", "RMS pointing error", "µrad"),
    "p9973_urad": ("pointing_urad", "p9973", "99.73rd-percentile pointing error", "µrad"),
    "max_rotation_urad": ("rotation_urad", "max", "max image-rotation error", "µrad"),
    "max_frame_time_s": ("frame_time_s", "max", "max time per image frame", "s"),
    "max_cross_scan_urad": ("cross_scan_urad", "max", "max cross-scan error", "µrad"),
    "max_along_scan_urad": ("along_scan_urad", "max", "max along-scan error", "µrad"),
    "max_smear_urad": ("smear_urad", "max", "max smear", "µrad"),
}


@dataclass(frozen=True)
class Check:
    """One criterion: the measured value against its limit."""

    name: str
    value: float | None
    limit: float
    unit: str
    passed: bool

    def describe(self) -> str:
        """One line: the measured value against its limit (or 'no data')."""
        label = CRITERIA[self.name][2]
        if self.value is None:
            return f"{label}: no data (limit {self.limit:g} {self.unit})"
        rel = "<=" if self.passed else ">"
        return f"{label} {self.value:.4g} {self.unit} {rel} {self.limit:g} {self.unit}"


@dataclass(frozen=True)
class Verdict:
    """Pass/fail with the checks made and, when failed, the reasons (one line each)."""

    passed: bool
    checks: tuple[Check, ...] = ()
    reasons: tuple[str, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict:
        """JSON-ready form (for summary.json)."""
        return {"passed": self.passed, "reasons": list(self.reasons),
                "checks": [asdict(c) | {"text": c.describe()} for c in self.checks]}

    def line(self) -> str:
        """One line: PASS/FAIL and the first reasons."""
        if self.passed:
            return "PASS" + (f" ({len(self.checks)} criteria)" if self.checks else " (no criteria)")
        more = len(self.reasons) - 2
        return "FAIL: " + "; ".join(self.reasons[:2]) + (f" (+{more} more)" if more > 0 else "")


def needed_statistics(criteria) -> set[str]:
    """The statistics the criteria ask for (so a summary computes only those and the basics)."""
    want = {"n", "max", "rms"}
    if criteria is not None and getattr(criteria, "p9973_urad", None) is not None:
        want.add("p9973")
    return want


def judge(summary: dict, criteria, *, status: str = "completed", reason: str | None = None) -> Verdict:
    """Judge a run's summary (:func:`bench.analysis.compare.summarize`) against the scene's criteria."""
    checks = []
    reasons = []
    if status != "completed":
        reasons.append(f"run {status}" + (f": {reason}" if reason else ""))
    if summary.get("frames", 0) == 0:
        reasons.append("no frames logged")
    for name, (section, stat, _label, unit) in CRITERIA.items():
        limit = getattr(criteria, name, None) if criteria is not None else None
        if limit is None:
            continue
        value = (summary.get(section) or {}).get(stat)
        ok = value is not None and value <= limit
        c = Check(name, value, float(limit), unit, ok)
        checks.append(c)
        if not ok:
            reasons.append(c.describe())
    return Verdict(not reasons, tuple(checks), tuple(reasons))


# -- per-frame verdicts ----------------------------------------------------------------------
#
# The per-frame criteria: criterion attribute -> (label, unit). Each is judged on every frame
# by judge_frames (the report's frames.csv and index.html and the pytest plugin use it): the
# pointing error of the source the run is judged on (truth sensor when the rig has one, else
# encoders), the image-rotation error, and the frame's time. RMS and the 99.73rd percentile
# are statistics of the whole run and stay run-level.
FRAME_CRITERIA = {
    "max_urad": ("pointing error", "µrad"),
    "max_rotation_urad": ("image-rotation error", "µrad"),
    "max_frame_time_s": ("time per frame", "s"),
    "max_cross_scan_urad": ("cross-scan error", "µrad"),
    "max_along_scan_urad": ("along-scan error", "µrad"),
    "max_smear_urad": ("smear", "µrad"),
}
PASS, FAIL, NA = "pass", "fail", "n/a"
FIRST_FAILING = 10  # failing frame ids listed in summaries (summary.json, JUnit properties)


@dataclass(frozen=True)
class FrameCheck:
    """One per-frame criterion on one frame: ``result`` is ``pass``, ``fail`` or ``n/a``
    (the criterion does not apply to the frame, ``why`` says why)."""

    name: str
    value: float | None
    limit: float
    result: str
    why: str = ""

    def describe(self) -> str:
        label, unit = FRAME_CRITERIA[self.name]
        if self.result == NA:
            return f"{label}: n/a ({self.why})"
        rel = "<=" if self.result == PASS else ">"
        return f"{label} {self.value:.4g} {unit} {rel} {self.limit:g} {unit}"


@dataclass(frozen=True)
class FrameVerdict:
    """The per-frame criteria on one logged frame."""

    repeat: int
    idx: int
    kind: str
    error_urad: float | None       # |pointing error| of the judged source
    rotation_urad: float | None    # |image-rotation error|
    time_s: float | None           # move + settle + read
    step: bool                     # a frame step (False: an approach slew)
    checks: tuple[FrameCheck, ...] = ()

    @property
    def id(self) -> str:
        """``repeat/index``, e.g. ``0/12``: the frame's key in the run log and frames.csv."""
        return f"{self.repeat}/{self.idx}"

    @property
    def passed(self) -> bool:
        return not any(c.result == FAIL for c in self.checks)

    @property
    def result(self) -> str:
        """``fail`` if any check fails, ``pass`` if one passes and none fails, else ``n/a``."""
        if not self.passed:
            return FAIL
        return PASS if any(c.result == PASS for c in self.checks) else NA

    def check(self, name: str) -> FrameCheck | None:
        return next((c for c in self.checks if c.name == name), None)

    def failures(self) -> list[str]:
        """One line per failed check."""
        return [c.describe() for c in self.checks if c.result == FAIL]


@dataclass(frozen=True)
class FrameVerdicts:
    """Every frame's verdict, with the source and limits they were judged on."""

    source: str
    limits: dict           # criterion -> limit, for the per-frame criteria the scene sets
    frames: tuple[FrameVerdict, ...]

    @property
    def failing(self) -> tuple[FrameVerdict, ...]:
        return tuple(f for f in self.frames if not f.passed)

    def counts(self, name: str) -> dict:
        """How many frames pass, fail and are n/a on one criterion."""
        out = {PASS: 0, FAIL: 0, NA: 0}
        for f in self.frames:
            c = f.check(name)
            if c is not None:
                out[c.result] += 1
        return out

    def to_dict(self, first: int = FIRST_FAILING) -> dict:
        """JSON-ready summary: the failing frames' count and first ids, per criterion too."""
        failing = self.failing
        return {"source": self.source, "limits": dict(self.limits), "frames": len(self.frames),
                "failing": len(failing), "failing_ids": [f.id for f in failing[:first]],
                "by_criterion": {n: self.counts(n) for n in self.limits}}

    def line(self, first: int = 5) -> str:
        """One line: how many frames fail, and the first ids."""
        failing = self.failing
        if not self.limits:
            return "no per-frame criteria"
        if not failing:
            return f"all {len(self.frames)} frames pass the per-frame criteria"
        ids = ", ".join(f.id for f in failing[:first]) + (", ..." if len(failing) > first else "")
        return f"{len(failing)} of {len(self.frames)} frames fail (repeat/index: {ids})"


def _abs(v) -> float | None:
    if v is None:
        return None
    v = abs(float(v))
    return v if math.isfinite(v) else None


def judge_frames(frames, criteria, resumed=()) -> FrameVerdicts:
    """Judge each logged frame (run-log dicts, in logged order) against the scene's per-frame
    criteria. The pointing error is the one :func:`bench.analysis.compare.summarize` judges (truth
    sensor when any frame has one, else encoders). The time per frame is judged as
    summarize's ``frame_time_s``: on frame steps only; an approach slew (first frame, to or
    from a space look, after a resume) is ``n/a`` for max_frame_time_s (its time is in
    ``slew_s``), unless the run has no frame steps at all. A frame with no value for a
    criterion is ``n/a`` for it (the run-level check fails only when no frame has data)."""
    from bench.analysis.compare import (SWEEP_SECTIONS, frame_steps, frame_time_judged, frame_times,
                                        pointing_source, sweep_figure, sweep_source)

    src = pointing_source(frames)
    ssrc = sweep_source(frames)
    col = "truth_err_urad" if src == "truth" else "enc_err_urad"
    limits = {n: float(getattr(criteria, n)) for n in FRAME_CRITERIA
              if criteria is not None and getattr(criteria, n, None) is not None}
    times = frame_times(frames)
    steps = frame_steps(frames, resumed)  # resumed: wall times of the resumed events
    judged = frame_time_judged(frames, steps, times)
    out = []
    for f, t, step, jt in zip(frames, times, steps, judged):
        err, rot, ft = _abs(f.get(col)), _abs(f.get("rotation_err_urad")), _abs(t)
        values = {"max_urad": err, "max_rotation_urad": rot, "max_frame_time_s": ft}
        for name, section in (("max_cross_scan_urad", "cross_scan_urad"),
                              ("max_along_scan_urad", "along_scan_urad"),
                              ("max_smear_urad", "smear_urad")):
            values[name] = _abs(sweep_figure(f, SWEEP_SECTIONS[section], ssrc))
        checks = []
        for name, limit in limits.items():
            v = values[name]
            if name == "max_frame_time_s" and not jt:
                checks.append(FrameCheck(name, v, limit, NA, "approach slew, reported apart"))
            elif v is None:
                checks.append(FrameCheck(name, None, limit, NA, "no data"))
            else:
                checks.append(FrameCheck(name, v, limit, PASS if v <= limit else FAIL))
        out.append(FrameVerdict(int(f["repeat"]), int(f["idx"]), str(f.get("kind") or ""),
                                err, rot, ft, step, tuple(checks)))
    return FrameVerdicts(src, limits, tuple(out))
