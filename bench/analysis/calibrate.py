"""Pointing-model calibration: fit the general gimbal of a rig from a calibration run.

Input: a completed run's frames (run log): the mechanical angles actually reached (encoder
angles by default; or the commanded ones) and the truth sensor's measured line of sight.
Model: the run's nominal mirror (planar, y45, x45, or a general one) perturbed by eight terms
(radians), as :meth:`bench.model.Mirror.perturbed` defines them — index offsets ``beta0``,
``alpha0``; outer-axis tilt (2); inner-axis tilt (2); mirror-normal tilt (2). Fit: Gauss–Newton
on the E/W and N/S residuals (model − truth sensor), central-difference Jacobian.

Why numpy Gauss–Newton and not scipy.optimize.least_squares: at most eight parameters and a
few hundred residuals, misalignments of µrad to mrad (the problem is linear to 1e-8 relative
around the nominal, so Gauss–Newton converges in 2–3 steps from zero); the Jacobian is needed
anyway for the rank analysis and the covariance; and it spares every worker a 40 MB
dependency.

Degenerate terms: some combinations move the line of sight exactly as others do (the normal
tilted about the inner axis is an α index offset; the inner axis and the normal turned
together about the outer axis are a β index offset). Columns of the Jacobian are taken in
:data:`TERMS` order; a column that the ones kept before it reproduce to ``rank_tol``
(relative) is not separable: it is held at zero and reported with the combination of kept
terms that absorbs it. Uncertainties are 1σ from ``σ² (JᵀJ)⁻¹``, ``σ²`` the residual variance.

Frames. The fitted index offsets live in the frame of the angles fitted on: with the
default encoder angles, the *encoder frame* (counts through the rig's ``zero_counts``).
Encoder angles see backlash and resonance, so they give the cleaner geometry; but a scan
positions the mirror through commanded angles (steps through the rig's ``home_deg``), which
count from another zero. The mean encoder-minus-commanded angle of the run (the home-switch
and encoder zero offsets, plus the mean backlash of the run's approach) relates the two, and
a calibration holds one gimbal with its index offsets given in both frames:
:attr:`Calibration.mirror` / :attr:`CalibrationFile.mirror` in the commanded frame (what the
planner inverts, the file's ``[mirror]`` table) and ``encoder_mirror`` in the encoder frame
(what the encoder angles go through when a scan compares them, :mod:`bench.analysis.compare`),
``beta0_enc = beta0_cmd - (encoder - commanded)``. The backlash of the approach direction
is what is left in a scan, and no pointing model can remove it.

Provenance. A calibration belongs to the rig it was fitted on: the file's
``[calibration.rig]`` table records what of that rig defines the two frames and the
hidden geometry (:func:`~bench.analysis.calibration_file.rig_identity`: name, seed, mounting, each axis's driver, steps per
revolution, gear ratio and home, each encoder's driver, resolution and zero) and its
SHA-256. A scan on a rig that differs is refused (:func:`~bench.analysis.calibration_file.rig_mismatch`), naming each
difference, unless forced. The file, its rig identity and these checks are
:mod:`bench.analysis.calibration_file`'s. Not recorded: ports and driver parameters, speeds, soft limits,
fault injection and the truth sensor (a calibrated rig is meant to scan without it).
"""
from __future__ import annotations

import datetime as _dt
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.analysis.calibration_file import rig_sha256, run_rig_identity
from bench.errors import InputError
from bench.model import Mirror
from bench.scene.config import load_calibration

TERMS = ("beta0", "alpha0", "outer_tilt_a", "outer_tilt_b", "inner_tilt_a", "inner_tilt_b",
         "normal_tilt_a", "normal_tilt_b")
TERM_LABELS = {
    "beta0": "β index offset (N/S)",
    "alpha0": "α index offset (E/W)",
    "outer_tilt_a": "outer axis tilt a",
    "outer_tilt_b": "outer axis tilt b",
    "inner_tilt_a": "inner axis tilt a",
    "inner_tilt_b": "inner axis tilt b",
    "normal_tilt_a": "mirror normal tilt a",
    "normal_tilt_b": "mirror normal tilt b",
}
ANGLES = ("encoder", "commanded")
MIN_FRAMES = 5            # 10 residuals for up to 8 terms, and a residual variance
RANK_TOL = 1e-6           # relative column residual below which a term is not separable
JAC_STEP = 1e-6           # rad: central differences, truncation ~1e-12 relative
URAD = 1e6


def perturbed_mirror(nominal: Mirror, p) -> Mirror:
    """``nominal`` perturbed by the eight terms ``p`` (radians, :data:`TERMS` order)."""
    p = [float(x) for x in p]
    return nominal.perturbed(beta0=p[0], alpha0=p[1], outer_tilt=(p[2], p[3]),
                             inner_tilt=(p[4], p[5]), normal_tilt=(p[6], p[7]))


def residuals(nominal: Mirror, p, beta, alpha, ew, ns) -> np.ndarray:
    """Model minus measured optical angles, shape (2N,): E/W of the N frames, then N/S (rad)."""
    f = perturbed_mirror(nominal, p).forward(beta, alpha)
    return np.concatenate([np.asarray(f.ew) - ew, np.asarray(f.ns) - ns])


def jacobian(nominal: Mirror, p, beta, alpha, ew, ns, cols=range(len(TERMS))) -> np.ndarray:
    """d residuals / d p for the terms ``cols``, shape (2N, len(cols)), central differences."""
    p = np.asarray(p, dtype=float)
    cols = list(cols)
    J = np.empty((2 * len(beta), len(cols)))
    for k, c in enumerate(cols):
        d = np.zeros(len(TERMS))
        d[c] = JAC_STEP
        J[:, k] = (residuals(nominal, p + d, beta, alpha, ew, ns)
                   - residuals(nominal, p - d, beta, alpha, ew, ns)) / (2 * JAC_STEP)
    return J


def separable_terms(J: np.ndarray, rank_tol: float = RANK_TOL):
    """Greedy column selection: (kept indices, {dropped index: {kept index: coefficient}}).

    A dropped term ``d`` moves the residuals as ``Σ coef_k · term_k`` of the kept ones: a
    value ``x`` of it is absorbed as ``coef_k · x`` into each kept term ``k``.
    """
    kept: list[int] = []
    dropped: dict[int, dict[int, float]] = {}
    for j in range(J.shape[1]):
        col = J[:, j]
        norm = float(np.linalg.norm(col))
        if norm == 0.0:
            dropped[j] = {}
            continue
        if kept:
            A = J[:, kept]
            coef, *_ = np.linalg.lstsq(A, col, rcond=None)
            left = float(np.linalg.norm(col - A @ coef)) / norm
            if left < rank_tol:
                dropped[j] = {k: float(c) for k, c in zip(kept, coef) if abs(c) > 1e-6}
                continue
        kept.append(j)
    return kept, dropped


@dataclass
class Fit:
    """A fitted pointing model. Angles in radians; residual statistics in µrad."""

    nominal: Mirror
    params: np.ndarray                  # (8,) TERMS order; non-separable terms held at 0
    sigma: np.ndarray                   # (8,) 1σ; NaN for the terms not fitted
    kept: list[int]
    absorbed: dict[int, dict[int, float]]   # dropped term -> {kept term: coefficient}
    correlation: np.ndarray             # (len(kept), len(kept))
    singular_values: np.ndarray         # of the full 8-term Jacobian at the nominal, column-scaled
    frames: int
    iterations: int
    rms_before: float
    max_before: float
    rms_after: float
    max_after: float
    residual_sigma: float               # rad, per angle

    @property
    def mirror(self) -> Mirror:
        """The fitted gimbal (in the frame of the angles it was fitted on)."""
        return perturbed_mirror(self.nominal, self.params)

    def absorbed_text(self, d: int) -> str:
        """``"-1 alpha0"``-style text: what the kept terms absorb of dropped term ``d``."""
        parts = [f"{c:+.4g} {TERMS[k]}" for k, c in self.absorbed[d].items()]
        return " ".join(parts) if parts else "no effect on the line of sight"


def _err_stats(r: np.ndarray) -> tuple[float, float]:
    """RMS and max (µrad) of the per-frame angular error from stacked (E/W, N/S) residuals."""
    n = r.size // 2
    e = np.hypot(r[:n], r[n:]) * URAD
    return float(np.sqrt(np.mean(e * e))), float(e.max())


def fit_pointing(nominal: Mirror, beta, alpha, ew, ns, *, rank_tol: float = RANK_TOL,
                 max_iter: int = 20) -> Fit:
    """Fit the eight :data:`TERMS` to frames at mechanical ``beta``, ``alpha`` seen at
    optical ``ew``, ``ns`` (rad, shape (N,)); non-separable terms are held at zero."""
    beta, alpha, ew, ns = (np.asarray(x, dtype=float).ravel() for x in (beta, alpha, ew, ns))
    n = beta.size
    if n < MIN_FRAMES:
        raise InputError(f"{n} frames with truth-sensor data; a pointing model needs at least "
                         f"{MIN_FRAMES}", "calibrate")
    p = np.zeros(len(TERMS))
    r = residuals(nominal, p, beta, alpha, ew, ns)
    if not np.all(np.isfinite(r)):
        raise InputError("the nominal mirror gives no line of sight for some frames "
                         "(angles not finite or grazing)", "calibrate")
    rms0, max0 = _err_stats(r)
    J = jacobian(nominal, p, beta, alpha, ew, ns)
    scale = np.linalg.norm(J, axis=0)
    sv = np.linalg.svd(J / np.where(scale > 0, scale, 1.0), compute_uv=False)
    kept, absorbed = separable_terms(J, rank_tol)
    if len(kept) >= 2 * n:
        raise InputError(f"{n} frames give {2 * n} residuals for {len(kept)} separable terms; "
                         "need more frames than that", "calibrate")
    cost = float(r @ r)
    it = 0
    for it in range(1, max_iter + 1):
        Jk = jacobian(nominal, p, beta, alpha, ew, ns, kept)
        step, *_ = np.linalg.lstsq(Jk, -r, rcond=None)
        # Gauss–Newton with step halving: the model is nearly linear at µrad-mrad scale, so
        # the full step is taken in practice; halving only guards a far-off start
        for _ in range(30):
            trial = p.copy()
            trial[kept] += step
            r_new = residuals(nominal, trial, beta, alpha, ew, ns)
            c_new = float(r_new @ r_new)
            if c_new <= cost or not np.isfinite(c_new):
                break
            step = step / 2
        if not c_new <= cost:
            break
        gain = cost - c_new
        p, r, cost = trial, r_new, c_new
        # converged: the step is far below any resolvable angle, or the cost stopped falling
        if float(np.max(np.abs(step))) < 1e-13 or gain <= 1e-10 * cost:
            break
    Jk = jacobian(nominal, p, beta, alpha, ew, ns, kept)
    dof = 2 * n - len(kept)
    s2 = cost / dof
    cov = s2 * np.linalg.pinv(Jk.T @ Jk)
    sig = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    sigma = np.full(len(TERMS), np.nan)
    sigma[kept] = sig
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sig, sig)
    rms1, max1 = _err_stats(r)
    return Fit(nominal=nominal, params=p, sigma=sigma, kept=kept, absorbed=absorbed,
               correlation=corr, singular_values=sv, frames=n, iterations=it,
               rms_before=rms0, max_before=max0, rms_after=rms1, max_after=max1,
               residual_sigma=math.sqrt(s2))


def effective_terms(fit: Fit, true_params) -> np.ndarray:
    """What the fit should find for a gimbal whose real terms are ``true_params`` (8, rad):
    the kept terms plus what they absorb of the non-separable ones (first order)."""
    t = np.asarray(true_params, dtype=float)
    out = np.zeros(len(TERMS))
    out[fit.kept] = t[fit.kept]
    for d, coefs in fit.absorbed.items():
        for k, c in coefs.items():
            out[k] += c * t[d]
    return out


# -- from a run log -------------------------------------------------------------------------------

_COLS = ["enc_beta", "enc_alpha", "cmd_beta", "cmd_alpha", "truth_ew", "truth_ns", "settle_ok"]


@dataclass
class Calibration:
    """A fit made from one run, with what a calibration file records about it."""

    fit: Fit
    angles: str
    run: dict                     # the run log's runs row (without the long texts)
    scene_name: str
    rig_name: str
    nominal_mode: str
    log_path: str
    frames_left_out: int
    enc_minus_cmd: tuple[float, float]    # mean encoder minus commanded angle (rad), ns, ew
    commanded_rms: float                  # µrad: fitted model on the commanded angles
    commanded_max: float
    approach: str = "direct"              # the calibration run's final approach to each target
    rig_identity: dict | None = None      # rig_identity() of the run's rig (None: unreadable)
    date: str = field(default_factory=lambda: _dt.datetime.now(_dt.timezone.utc)
                      .strftime("%Y-%m-%dT%H:%M:%SZ"))

    @property
    def command_offsets(self) -> tuple[float, float]:
        """Index offsets (beta0, alpha0) in the commanded frame (rad): what a scan needs."""
        p = self.fit.params
        if self.angles == "commanded":
            return float(p[0]), float(p[1])
        return float(p[0] + self.enc_minus_cmd[0]), float(p[1] + self.enc_minus_cmd[1])

    @property
    def encoder_offsets(self) -> tuple[float, float]:
        """Index offsets (beta0, alpha0) in the encoder frame (rad): what encoder angles need."""
        b0, a0 = self.command_offsets
        return b0 - self.enc_minus_cmd[0], a0 - self.enc_minus_cmd[1]

    def _with_offsets(self, b0: float, a0: float) -> Mirror:
        m = self.fit.mirror
        return Mirror(m.outer_axis, m.inner_axis, m.rest_normal,
                      beta0=self.fit.nominal.beta0 + b0, alpha0=self.fit.nominal.alpha0 + a0)

    @property
    def mirror(self) -> Mirror:
        """The calibrated gimbal for scanning (commanded-frame index offsets)."""
        return self._with_offsets(*self.command_offsets)

    @property
    def encoder_mirror(self) -> Mirror:
        """The calibrated gimbal for encoder angles (encoder-frame index offsets)."""
        return self._with_offsets(*self.encoder_offsets)

    def to_dict(self) -> dict:
        """Everything printed or written, as plain JSON-able values (angles in µrad)."""
        f = self.fit
        terms = {}
        for i, name in enumerate(TERMS):
            if i in f.kept:
                terms[name] = {"value_urad": f.params[i] * URAD, "sigma_urad": f.sigma[i] * URAD}
        b0, a0 = self.command_offsets
        corr = []
        for a in range(len(f.kept)):
            for b in range(a + 1, len(f.kept)):
                c = float(f.correlation[a, b])
                if abs(c) > 0.9:
                    corr.append({"terms": [TERMS[f.kept[a]], TERMS[f.kept[b]]], "correlation": c})
        return {
            "run_id": int(self.run["id"]), "log": self.log_path, "scene": self.scene_name,
            "scene_path": self.run["scene_path"], "scene_sha256": self.run["scene_hash"],
            "rig": self.rig_name, "rig_path": self.run.get("rig_path"),
            "rig_sha256": None if self.rig_identity is None else rig_sha256(self.rig_identity),
            "run_started_utc": _utc(self.run.get("start")), "calibrated_utc": self.date,
            "nominal_mode": self.nominal_mode, "angles": self.angles, "approach": self.approach,
            "frames": f.frames, "frames_left_out": self.frames_left_out,
            "iterations": f.iterations,
            "terms": terms,
            "not_separable": {TERMS[d]: f.absorbed_text(d) for d in f.absorbed},
            "strong_correlations": corr,
            "command_offsets_urad": {"beta0": b0 * URAD, "alpha0": a0 * URAD},
            "encoder_minus_commanded_urad": {"ns": self.enc_minus_cmd[0] * URAD,
                                             "ew": self.enc_minus_cmd[1] * URAD},
            "residual_before_urad": {"rms": f.rms_before, "max": f.max_before},
            "residual_after_urad": {"rms": f.rms_after, "max": f.max_after},
            "residual_commanded_urad": {"rms": self.commanded_rms, "max": self.commanded_max},
            "residual_sigma_urad": f.residual_sigma * URAD,
            # of the eight-term Jacobian at the nominal, columns scaled to unit norm: the
            # zeros are the non-separable combinations, the small ones the weakly determined
            "singular_values": [float(x) for x in f.singular_values],
            "rig_identity": self.rig_identity,
        }


def _utc(t) -> str | None:
    if t is None:
        return None
    return _dt.datetime.fromtimestamp(float(t), _dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _scene_data(run: dict) -> dict:
    """The run's logged scene text, parsed (InputError if it is not TOML)."""
    import tomllib

    try:
        return tomllib.loads(run["scene_text"])
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"run {run['id']}: its logged scene text is not TOML ({exc})",
                         "calibrate") from None


def _nominal_of(run: dict, data: dict) -> tuple[Mirror, str]:
    """The run's nominal mirror (from its parsed scene ``data``) and its mode name."""
    from bench.scene.config import mirror_from_table

    table = data.get("mirror", {})
    if isinstance(table, dict) and "calibration" in table:
        # a run scanned with a calibrated mirror: refit from that gimbal's nominal mode
        cal = load_calibration(Path(run["scene_path"]).parent / str(table["calibration"]))
        return (Mirror.named(cal.nominal) if cal.nominal != "general" else cal.mirror), cal.nominal
    mirror, mode = mirror_from_table(table, f"run {run['id']} scene {run['scene_path']}")
    return mirror, mode


def _rig_name(run: dict) -> str:
    import tomllib

    text = run.get("rig_text") or ""
    for parse in (tomllib.loads, json.loads):
        try:
            data = parse(text)
        except ValueError:
            continue
        if isinstance(data, dict):
            return str(data.get("name") or Path(str(run.get("rig_path") or "rig")).stem)
    return Path(str(run.get("rig_path") or "rig")).stem


def calibrate_run(log, run_id: int, *, angles: str = "encoder",
                  rank_tol: float = RANK_TOL) -> Calibration:
    """Fit the pointing model to run ``run_id`` of an open :class:`bench.store.runlog.RunLog`,
    using ``angles`` = "encoder" or "commanded" mechanical angles."""
    if angles not in ANGLES:
        raise InputError(f"angles must be one of {', '.join(ANGLES)}, got {angles!r}", "--angles")
    run = log.run(run_id)  # RunLogError (bad input) if absent
    if run["status"] != "completed":
        raise InputError(f"run {run_id} is {run['status']}, not completed; calibrate from a "
                         "completed calibration run", "calibrate")
    rows = log.frames(run_id, _COLS)
    with_truth = [f for f in rows if f["truth_ew"] is not None and f["truth_ns"] is not None]
    if not with_truth:
        raise InputError(f"run {run_id} has no truth-sensor data ({len(rows)} frames); "
                         "calibration needs a rig with a truth sensor", "calibrate")
    good = [f for f in with_truth if f["settle_ok"] != 0]  # settle timeouts: mirror still moving
    data = _scene_data(run)
    nominal, mode = _nominal_of(run, data)
    a = {c: np.array([f[c] for f in good], dtype=float) for c in _COLS[:6]}
    src = "enc" if angles == "encoder" else "cmd"
    fit = fit_pointing(nominal, a[f"{src}_beta"], a[f"{src}_alpha"], a["truth_ew"], a["truth_ns"],
                       rank_tol=rank_tol)
    emc = (float(np.mean(a["enc_beta"] - a["cmd_beta"])),
           float(np.mean(a["enc_alpha"] - a["cmd_alpha"])))
    cal = Calibration(fit=fit, angles=angles, run={k: v for k, v in run.items()
                                                   if k not in ("scene_text", "rig_text")},
                      scene_name=_scene_name(run, data), rig_name=_rig_name(run), nominal_mode=mode,
                      log_path=str(log.path), frames_left_out=len(rows) - len(good),
                      enc_minus_cmd=emc, commanded_rms=0.0, commanded_max=0.0,
                      approach=_approach_of(data), rig_identity=run_rig_identity(run))
    # what a scan with this calibration can expect: the commanded angles through it
    fw = cal.mirror.forward(a["cmd_beta"], a["cmd_alpha"])
    r = np.concatenate([np.asarray(fw.ew) - a["truth_ew"], np.asarray(fw.ns) - a["truth_ns"]])
    cal.commanded_rms, cal.commanded_max = _err_stats(r)
    return cal


def _approach_of(data: dict) -> str:
    """The calibration run's final approach ("direct", "positive", "negative") from its parsed
    scene: the commanded index offsets carry half the backlash dead band of that approach."""
    scan = data.get("scan", {})
    value = scan.get("approach", "direct") if isinstance(scan, dict) else "direct"
    return value if value in ("direct", "positive", "negative") else "direct"


def _scene_name(run: dict, data: dict) -> str:
    name = data.get("name")
    return str(name) if isinstance(name, str) else Path(run["scene_path"]).stem
