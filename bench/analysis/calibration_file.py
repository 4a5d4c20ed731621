"""Calibration files: writing one (a scene-style ``[mirror]`` table and the ``[calibration]``
provenance of the fit), the rig it belongs to (:func:`rig_identity` and its SHA-256), and the
checks a scan makes before it uses one (fitted on this rig; with this approach). Reading a
file is :func:`bench.scene.config.load_calibration`'s, beside the scenes that name it."""
from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np

from bench.errors import InputError
from bench.scene.config import CalibrationFile, load_calibration


def rig_identity(rig) -> dict:
    """What of a rig a calibration depends on, as a flat ``{dotted key: value}`` dict in the
    rig file's units: name, simulated, seed (a simulated rig's hidden errors), mounting, and
    per axis the driver, steps per revolution, gear ratio and home angle (the commanded
    frame), per encoder the driver, counts per revolution and zero (the encoder frame).

    ``rig`` is a :class:`bench.scene.config.RigConfig` or its ``dataclasses.asdict`` (as a run log
    records a rig with no file behind it)."""
    import dataclasses

    d = rig if isinstance(rig, dict) else dataclasses.asdict(rig)
    g = lambda x: float(f"{float(x):.12g}")  # noqa: E731 - the same on both sides of a check
    out = {"name": str(d["name"]), "simulated": bool(d["simulated"]), "seed": int(d["seed"]),
           "mounting_deg": [g(x) for x in d.get("mounting_deg") or (0.0, 0.0, 0.0)]}
    for r in ("ns", "ew"):
        a = d["axes"][r]
        out[f"axes.{r}.driver"] = str(a["driver"])
        out[f"axes.{r}.steps_per_rev"] = g(a["steps_per_rev"])
        out[f"axes.{r}.gear_ratio"] = g(a["gear_ratio"])
        out[f"axes.{r}.home_deg"] = g(math.degrees(float(a["home"])))
    for r in ("ns", "ew"):
        e = d["encoders"][r]
        out[f"encoders.{r}.driver"] = str(e["driver"])
        out[f"encoders.{r}.counts_per_rev"] = g(float(e["counts_per_rad"]) * 2.0 * math.pi)
        out[f"encoders.{r}.zero_counts"] = int(e["zero_counts"])
    return out


def rig_sha256(identity: dict) -> str:
    """SHA-256 of a :func:`rig_identity` (canonical JSON, sorted keys)."""
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()


def run_rig_identity(run: dict) -> dict:
    """:func:`rig_identity` of the rig a logged run ran on, parsed from its logged text
    (the rig file's TOML, the built-in rig's JSON, or a rig config's JSON)."""
    from bench.scene.config import logged_rig

    where = f"run {run['id']} rig {run.get('rig_path') or ''}".rstrip()
    try:
        rig = logged_rig(run.get("rig_text") or "", where)
    except InputError as exc:
        if exc.where == where:  # neither TOML nor JSON
            raise InputError("the run's logged rig text is neither TOML nor JSON; cannot record "
                             "the rig this calibration belongs to", where) from None
        raise InputError(f"the run's logged rig is not a valid rig today: {exc}", "calibrate") from None
    try:
        return rig_identity(rig)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"the run's logged rig is incomplete ({exc}); cannot record the "
                         "rig this calibration belongs to", where) from None


def approach_mismatch(scene) -> str | None:
    """A one-line warning when ``scene`` scans with another approach than its calibration
    was fitted with (the index offsets then miss by up to half the backlash), else None."""
    cal = getattr(scene, "calibration", None)
    if cal is None:
        return None
    fitted = cal.provenance.get("approach", "direct")
    used = getattr(scene, "approach", "direct")
    if fitted == used:
        return None
    return (f"calibration {cal.path} was fitted with approach = \"{fitted}\", this scan uses "
            f"approach = \"{used}\": expect up to half the backlash dead band of extra error; "
            "calibrate with the approach you scan with")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return repr(v) if math.isfinite(v) else "nan"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if v is None:
        return '""'
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _key(k: str) -> str:
    return k if all(c.isalnum() or c in "_-" for c in k) else json.dumps(k)


def calibration_toml(cal) -> str:
    """The calibration file's text of ``cal`` (a :class:`bench.analysis.calibrate.Calibration`):
    a scene-style ``[mirror]`` table (mode general, the commanded-frame gimbal) and a
    ``[calibration]`` table of provenance."""
    m = cal.mirror
    d = cal.to_dict()
    lines = [
        f"# Pointing-model calibration of run {d['run_id']} ({d['scene']} on rig {d['rig']}), "
        f"written by `bench calibrate` {d['calibrated_utc']}.",
        "# Use it from a scene ([mirror] calibration = \"this file\") or with "
        "`bench scan SCENE --calibration FILE`.",
        "# It belongs to this rig: another rig has other misalignments.",
        "[mirror]",
        'mode = "general"',
        f"outer_axis = {_toml_value(list(m.outer_axis))}",
        f"inner_axis = {_toml_value(list(m.inner_axis))}",
        f"rest_normal = {_toml_value(list(m.rest_normal))}",
        f"beta0_deg = {_toml_value(math.degrees(m.beta0))}",
        f"alpha0_deg = {_toml_value(math.degrees(m.alpha0))}",
        "",
        "[calibration]",
    ]
    tables = {}
    for k, v in d.items():
        if k in ("terms", "not_separable", "rig_identity"):
            tables[k] = v
            continue
        if k == "strong_correlations":
            v = [f"{a} / {b}: {c:+.3f}" for (a, b), c in ((x["terms"], x["correlation"]) for x in v)]
        if v is None:
            continue
        lines.append(f"{_key(k)} = {_toml_value(v)}")
    lines += ["", "[calibration.terms]   # fitted, in the frame of the angles fitted on (µrad)"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in tables["terms"].items()]
    lines += ["", "[calibration.not_separable]   # held at 0; a value x of it is absorbed as shown"]
    lines += [f"{k} = {_toml_value(v)}" for k, v in tables["not_separable"].items()]
    if tables.get("rig_identity") is not None:
        lines += ["", rig_identity_toml(tables["rig_identity"]).rstrip("\n")]
    return "\n".join(lines) + "\n"


def rig_identity_toml(identity: dict) -> str:
    """The ``[calibration.rig_identity]`` table of a calibration file (its ``rig_sha256``
    goes in ``[calibration]``)."""
    lines = ["[calibration.rig_identity]   # the rig it was fitted on (rig_sha256): "
             "`bench scan` refuses another"]
    lines += [f"{_key(k)} = {_toml_value(v)}" for k, v in identity.items()]
    return "\n".join(lines) + "\n"


def write_calibration(cal, path) -> Path:
    """Write the calibration file (creating its folder); returns the path."""
    p = Path(path)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(calibration_toml(cal), encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot write: {exc.strerror}", str(p)) from None
    return p


def _show(v) -> str:
    return repr(v) if isinstance(v, str) else json.dumps(v)


def rig_mismatch(cal: CalibrationFile, rig_cfg) -> str | None:
    """Why the calibration ``cal`` does not belong to the rig ``rig_cfg`` (one line naming
    each difference of :func:`rig_identity`), or None when it was fitted on this rig."""
    if cal.rig_sha256 is None:
        run, log = cal.provenance.get("run_id"), cal.provenance.get("log")
        how = (f"bench calibrate {run} --log {log} --out {cal.path}" if run is not None and log
               else f"bench calibrate RUN --log LOG --out {cal.path}, from a calibration run "
                    "on this rig")
        return ("records no rig it was fitted on (written before calibration files recorded "
                f"their rig, or by hand), so it cannot be checked against rig "
                f"{rig_cfg.name!r}; refit it: {how}")
    here = rig_identity(rig_cfg)
    there = cal.rig_identity or {}
    missing = object()
    diffs = []
    for k in list(here) + [k for k in there if k not in here]:
        a, b = there.get(k, missing), here.get(k, missing)
        if a != b:
            diffs.append(f"{k} {'(none)' if a is missing else _show(a)} there, "
                         f"{'(none)' if b is missing else _show(b)} here")
    if not diffs:
        if rig_sha256(there) == cal.rig_sha256:
            return None
        diffs = ["its rig_identity table does not match its rig_sha256 (edited by hand?)"]
    return (f"was fitted on rig {there.get('name', '?')!r}, not on this one "
            f"({rig_cfg.path}): " + "; ".join(diffs) + "; refit on this rig")


FORCE_HINT = "or pass --force-calibration to scan with it anyway"


def check_calibration_rig(scene, rig_cfg, *, force: bool = False) -> str | None:
    """Refuse (InputError naming the calibration file) a scene whose calibration was not
    fitted on ``rig_cfg``; with ``force`` return the difference instead (the caller logs
    the override). None when the scene has no calibration or it belongs to this rig."""
    cal = getattr(scene, "calibration", None)
    if cal is None:
        return None
    why = rig_mismatch(cal, rig_cfg)
    if why is None or force:
        return why
    key = "calibration.rig_sha256" if cal.rig_sha256 is not None else "calibration"
    raise InputError(f"{why}, {FORCE_HINT}", f"{cal.path}:{key}")


def apply_calibration(scene, path):
    """``scene`` with its mirror replaced by the calibration file at ``path`` (the CLI's
    ``--calibration`` override); InputError naming the file and key if it is bad."""
    import dataclasses

    cal = load_calibration(path)
    return dataclasses.replace(scene, mirror=cal.mirror, mirror_mode="general", calibration=cal)
