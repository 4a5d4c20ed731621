"""The plan's duration estimate against the simulated scan time (summary ``scan_time_s``).

The simulated clock makes a run's scan time a deterministic function of scene, rig and seed;
the estimate is the planner's model (bench/scene/estimate.py docstring): move legs as the engine
paces them, the dwell, or the expected encoder settle under the rig's resonance and reading
noise, with its spread ``settle_sd_s``. Shipped scenes on the shipped simulated rigs must be
within 5 %; generated scenes go through the same code path and must agree with the model:
exactly where it has no noise (dwell), within its own stated spread where it has (encoder).
"""
from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.scene.config import DEFAULT_RIG, load_rig, load_scene, rig_from_dict
from bench.run.engine import EngineOptions
from bench.run.session import run_scene
from bench.errors import InputError
from bench.scene.planner import make_plan

ROOT = Path(__file__).resolve().parents[2]
SCENES = ("point", "sector", "calibration_grid", "full_disk")
RIGS = ("sim", "sim-serial", "sim-can")
TOLERANCE = 0.05  # the requirement for shipped scenes

# a deterministic model must match to the float rounding of a few hundred clock sleeps
EXACT = 1e-9


_CHARGED: dict[str, bool] = {}


def wire_charged(rig_cfg) -> bool:
    """Does this simulated rig's clock move while a driver talks to an emulator (the fakes
    charging the wire time of :mod:`timebase.wire`)? One encoder read on the open rig, asked
    once per rig. The estimate always includes its bus time (``bus_s``); until the fakes
    charge it, the runs it is compared with are without it, and the comparison says so."""
    from bench.run.rig import open_rig

    if rig_cfg.name not in _CHARGED:
        with open_rig(rig_cfg) as r:
            t0 = r.clock.now()
            r.encoders["ns"].read()
            _CHARGED[rig_cfg.name] = r.clock.now() > t0
    return _CHARGED[rig_cfg.name]


def comparable(plan, rig_cfg):
    """The estimate to compare a run with: the plan's on a rig whose clock charges the wire;
    on one that does not (yet), the same model with every transaction free
    (``estimate(..., bus=False)``), its bus time kept as ``bus_s`` and ``charged`` False."""
    if wire_charged(rig_cfg):
        return plan
    from types import SimpleNamespace

    from bench.scene.estimate import Pacing, estimate

    e = estimate(plan.frames, plan.scene, rig_cfg, plan.pacing or Pacing.of(), bus=False)
    return SimpleNamespace(scene=plan.scene, frames=plan.frames, settle_s=e.settle_s,
                           settle_sd_s=e.settle_sd_s, settle_range_s=e.settle_range_s,
                           settle_timeouts=e.settle_timeouts, bus_s=plan.bus_s, charged=False,
                           estimated_duration_s=e.slew_s + e.settle_s + e.bus_s + e.overhead_s)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """(plan, simulated scan time, the estimate to compare it with) per (scene, rig), each
    run once for the module."""
    cache = {}

    def get(scene: str, rig: str):
        if (scene, rig) not in cache:
            path = ROOT / "scenes" / f"{scene}.toml"
            rig_cfg = load_rig(ROOT / "rigs" / f"{rig}.toml")
            plan = make_plan(load_scene(path), rig_cfg)
            out = tmp_path_factory.mktemp(f"{scene}-{rig}")
            res = run_scene(path, rig_cfg=rig_cfg, out_dir=out)
            assert res.status == "completed", res.reason
            cache[scene, rig] = plan, res.summary["scan_time_s"], comparable(plan, rig_cfg)
        return cache[scene, rig]

    return get


def _table_row(scene, rig, plan, actual) -> str:
    est = plan.estimated_duration_s
    err = 100 * (est - actual) / actual
    return (f"{scene:<17} {rig:<11} {est:9.3f} {actual:9.3f} {err:+7.2f} % "
            f"(settle {plan.settle_s:.3f} +- {plan.settle_sd_s:.3f} s, bus {plan.bus_s:.3f} s"
            f"{'' if getattr(plan, 'charged', True) else ', not charged by this rig yet'})")


# combinations known to fall outside 5 % (strict xfail: a change that brings one inside fails
# until its mark goes). sector on sim-serial (seed 2, +2 sd of the scatter over seeds) was one
# until the engine polled at the predicted end of each move (-1.4 % since). sector on sim was
# one (-7.2 %, the encoder settle's 4.0 ms period near half the 120 Hz ring period) until the
# settle sampled at a fixed rate start to start and the model took each encoder's sample, and
# each drive's start, when the device acts on the request (bench.scene.buscost
# encoder_sample_at, move_starts): the ring's phase at the samples decides a lightly damped
# settle, and half the TCP latency was a quarter of a sample period of phase (+0.7 % since).
KNOWN_OUTSIDE: dict[tuple[str, str], str] = {}
# combinations within 5 % but outside the settle model's own spread (strict xfail as above)
KNOWN_SPREAD: dict[tuple[str, str], str] = {}


@pytest.mark.parametrize("rig", RIGS)
@pytest.mark.parametrize("scene", SCENES)
def test_shipped_scene_estimate_within_5_percent(runs, scene, rig, request):
    if (scene, rig) in KNOWN_OUTSIDE:
        request.applymarker(pytest.mark.xfail(strict=True, reason=KNOWN_OUTSIDE[scene, rig]))
    _, actual, plan = runs(scene, rig)
    print(_table_row(scene, rig, plan, actual))
    assert plan.bus_s > 0.0            # the estimate counts the bus
    assert abs(plan.estimated_duration_s - actual) <= TOLERANCE * actual, \
        _table_row(scene, rig, plan, actual)


@pytest.mark.parametrize("rig", RIGS)
@pytest.mark.parametrize("scene", SCENES)
def test_shipped_scene_within_the_models_own_spread(runs, scene, rig, request):
    """Every shipped combination: exact where the model has no noise, within its stated
    spread where it has (``_agrees``); the known exceptions are strict xfails."""
    if (scene, rig) in KNOWN_SPREAD:
        request.applymarker(pytest.mark.xfail(strict=True, reason=KNOWN_SPREAD[scene, rig]))
    _, actual, plan = runs(scene, rig)
    _agrees(plan, actual)


def _agrees(plan, actual) -> None:
    """The run is one realisation of what the model simulates. Moves and dwells have no
    noise: exact. Encoder settles: the run's settle total (scan time less the exactly
    modelled moves and overhead) within the wider of mean +- 4 sd and the least..greatest of
    the model's realisations (one settle is skewed: early at a kind phase, or a whole decay
    later), widened by one encoder sample, and one more per frame expected to time out (a
    timeout on the sample grid is a float tie in the engine: clock minus arrival against
    timeout_s)."""
    est = plan.estimated_duration_s
    err = est - actual
    if plan.settle_sd_s == 0.0 and plan.scene.settle.kind == "dwell":
        # exact but for the bus time where it is charged: Zaber message ids of one or two
        # digits, the truth sensor's answer a digit longer or shorter (a byte per transaction)
        slack = 0.02 * plan.bus_s if getattr(plan, "charged", True) else 0.0
        assert abs(err) <= EXACT * max(1.0, actual) * max(1, len(plan.frames)) + slack, (err, actual)
        return
    settle = actual - (est - plan.settle_s)
    q = EngineOptions().sample_s * (1 + plan.settle_timeouts)
    lo = min(plan.settle_range_s[0], plan.settle_s - 4 * plan.settle_sd_s) - q
    hi = max(plan.settle_range_s[1], plan.settle_s + 4 * plan.settle_sd_s) + q
    assert lo <= settle <= hi, (settle, plan.settle_s, plan.settle_sd_s, plan.settle_range_s,
                                plan.settle_timeouts)


def test_moves_and_dwells_are_exact_and_settle_is_what_differs(runs):
    """The full disk (dwell rule) is exact to the clock's rounding; the sector's whole
    difference is in its encoder settles (the moves are modelled exactly)."""
    _, actual, plan = runs("full_disk", "sim")
    assert plan.settle_sd_s == 0.0
    slack = 0.02 * plan.bus_s if getattr(plan, "charged", True) else 0.0
    assert abs(plan.estimated_duration_s - actual) < 1e-6 + slack
    _, actual, plan = runs("sector", "sim")
    assert plan.settle_sd_s > 0.0
    assert plan.estimated_duration_s != actual  # noise-driven: not a replay of the seed


def test_encoder_settle_mean_matches_the_mean_over_seeds(tmp_path):
    """The estimate is an expectation over encoder noise: the mean scan time over several
    seeds (rigs identical but for the seed) must sit within 3 standard errors of it, and the
    seeds' scatter must be the spread the model states (within a factor of 3: six seeds)."""
    path = ROOT / "scenes" / "sector.toml"
    scene = load_scene(path)
    times = []
    for seed in range(11, 17):
        d = copy.deepcopy(DEFAULT_RIG)
        d["seed"] = seed
        rig = rig_from_dict(d, f"seed-{seed}.toml")
        times.append(run_scene(path, scene=scene, rig_cfg=rig,
                               out_dir=tmp_path / str(seed)).summary["scan_time_s"])
    plan = comparable(make_plan(scene, rig), rig)
    times = np.array(times)
    sem = plan.settle_sd_s / math.sqrt(len(times))
    assert abs(times.mean() - plan.estimated_duration_s) <= 3 * sem, (times, plan.settle_sd_s)
    assert plan.settle_sd_s / 3 < times.std(ddof=1) < 3 * plan.settle_sd_s, times


# ----------------------------------------------------------------------------- generated

@st.composite
def scenes(draw):
    """Small step-stare scenes: a box (or a small sector) of a few frames, any frame size,
    overlap, settle rule, approach and repeats."""
    frame = round(draw(st.floats(0.5, 2.0)), 3)
    overlap = round(draw(st.floats(0.0, 0.3)), 2)
    if draw(st.booleans()):
        w, h = (draw(st.floats(0.3, 2.2)) * frame for _ in range(2))
        c_ew, c_ns = draw(st.floats(-6.0, 6.0)), draw(st.floats(-5.0, 5.0))
        region = (f'kind = "box"\new_min_deg = {c_ew - w / 2:.4f}\new_max_deg = {c_ew + w / 2:.4f}\n'
                  f'ns_min_deg = {c_ns - h / 2:.4f}\nns_max_deg = {c_ns + h / 2:.4f}')
    else:
        # near the sub-satellite point one degree of optical angle spans ~5.6 deg of latitude
        lat, lon = draw(st.floats(-30.0, 30.0)), draw(st.floats(-30.0, 30.0))
        size = draw(st.floats(0.3, 2.0)) * frame * 5.6
        region = (f'kind = "sector"\nsub_lon_deg = 0.0\nlat_min_deg = {lat:.3f}\n'
                  f'lat_max_deg = {lat + size:.3f}\nlon_min_deg = {lon:.3f}\n'
                  f'lon_max_deg = {lon + size:.3f}')
    if draw(st.booleans()):
        settle = f'kind = "dwell"\ndwell_s = {draw(st.floats(0.0, 0.05)):.4f}'
    else:
        dwell = draw(st.floats(0.0, 0.01))
        timeout = draw(st.floats(max(dwell, 0.02), 0.5))
        settle = (f'kind = "encoder"\ncounts = {draw(st.integers(5, 60))}\n'
                  f'dwell_s = {dwell:.4f}\ntimeout_s = {timeout:.4f}')
    approach = draw(st.sampled_from(["direct", "positive", "negative"]))
    repeats = draw(st.integers(1, 2))
    return (f'[mirror]\nmode = "planar"\n[region]\n{region}\n[frame]\new_deg = {frame}\n'
            f'ns_deg = {frame}\noverlap = {overlap}\n[scan]\napproach = "{approach}"\n'
            f'repeats = {repeats}\n[settle]\n{settle}\n')


@settings(max_examples=8, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(text=scenes(), rig=st.sampled_from(RIGS))
def test_generated_scene_estimate_agrees_with_the_run(tmp_path_factory, text, rig):
    out = tmp_path_factory.mktemp("gen")
    path = out / "scene.toml"
    path.write_text(text, encoding="utf-8")
    rig_cfg = load_rig(ROOT / "rigs" / f"{rig}.toml")
    try:
        plan = make_plan(load_scene(path), rig_cfg)
        plan.check_limits(rig_cfg)
    except InputError as exc:
        # a scene the planner refuses (beyond the limb, the reach): nothing to time; never
        # one it merely failed to cover (a box a little smaller than a frame once did)
        assert "could not cover" not in str(exc), str(exc)
        return
    if len(plan.frames) > 16:
        return  # keep the suite fast: the shipped scenes cover long plans
    res = run_scene(path, rig_cfg=rig_cfg, out_dir=out)
    assert res.status == "completed", res.reason
    _agrees(comparable(plan, rig_cfg), res.summary["scan_time_s"])


# ----------------------------------------------------------------------------- rig keys

SMALL = ('[mirror]\nmode = "planar"\n[region]\nkind = "box"\new_min_deg = 2\new_max_deg = 5\n'
         'ns_min_deg = -3\nns_max_deg = -1\n[frame]\new_deg = 1\nns_deg = 1\n[settle]\n'
         'kind = "encoder"\ncounts = 15\ndwell_s = 0.002\ntimeout_s = 0.4\n')


@pytest.mark.parametrize("dynamics", [{"resonance_hz": 60.0}, {"damping_ratio": 0.05}])
def test_dynamics_keys_drive_both_the_plant_and_the_model(tmp_path, dynamics):
    """A rig stating other dynamics changes the simulated scan time, and the estimate follows
    it: the keys reach the plant and the model alike."""
    path = tmp_path / "small.toml"
    path.write_text(SMALL, encoding="utf-8")
    scene = load_scene(path)
    d = copy.deepcopy(DEFAULT_RIG)
    for role in ("ns", "ew"):
        d["axes"][role].update(dynamics)
    base, other = load_rig(None), rig_from_dict(d, "other.toml")
    plans = [comparable(make_plan(scene, r), r) for r in (base, other)]
    times = [run_scene(path, scene=scene, rig_cfg=r, out_dir=tmp_path / str(i))
             .summary["scan_time_s"] for i, r in enumerate((base, other))]
    for plan, t in zip(plans, times):
        _agrees(plan, t)
    # the change is far beyond either estimate's spread: the test sees it
    gap = abs(plans[1].settle_s - plans[0].settle_s)
    assert gap > 4 * (plans[0].settle_sd_s + plans[1].settle_sd_s)
    assert (times[1] - times[0]) * (plans[1].settle_s - plans[0].settle_s) > 0


def test_settle_estimate_s_overrides_the_model(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(SMALL, encoding="utf-8")
    scene = load_scene(path)
    d = copy.deepcopy(DEFAULT_RIG)
    d["settle_estimate_s"] = 0.03
    plan = make_plan(scene, rig_from_dict(d, "override.toml"))
    model = make_plan(scene, load_rig(None))
    assert plan.settle_s == pytest.approx(0.03 * len(plan.frames), rel=1e-12)
    assert plan.settle_sd_s == 0.0 and plan.slew_s == model.slew_s
    d["settle_estimate_s"] = 5.0  # beyond the rule's timeout: the timeout bounds it
    assert make_plan(scene, rig_from_dict(d, "o.toml")).settle_s == \
        pytest.approx(0.4 * len(plan.frames), rel=1e-12)


def test_the_planners_pacing_defaults_are_the_engines():
    """Pacing.of(None) (what bench plan uses) is the pacing of the engine's default options."""
    from bench.run.engine import EngineOptions
    from bench.scene.estimate import Pacing

    assert Pacing.of(None) == Pacing.of(EngineOptions()) == Pacing()


# ----------------------------------------------------------------------------- sampling


@pytest.mark.parametrize("probe_s,gaps", [(0.5, [2.0, 2.0, 2.0]), (3.0, [3.0, 3.0, 3.0]),
                                          (0.0, [2.0, 2.0, 2.0])])
def test_fixed_rate_probes_begin_every_poll_s_or_back_to_back(probe_s, gaps):
    """wait_for(fixed_rate=True): a probe begins poll_s after the last one began, however long
    the probe took, or at once when it took longer (the settle's sampling rate: the model's
    period max(sample_s, read_s)); without it the probe's time adds to every gap."""
    from bench.run.wait import wait_for

    for fixed, want in ((True, gaps), (False, [probe_s + 2.0] * 3)):
        clock = [0.0]
        began: list[float] = []

        def probe():
            began.append(clock[0])
            clock[0] += probe_s
            return "done" if len(began) == 4 else None

        def sleep(dt):
            assert dt > 0.0
            clock[0] += dt

        assert wait_for(probe, now=lambda: clock[0], sleep=sleep, poll_s=2.0, start=0.0,
                        timeout_s=100.0, on_timeout=lambda: "timeout", fixed_rate=fixed) == "done"
        assert np.diff(began) == pytest.approx(want, abs=1e-12), (fixed, began)


@pytest.mark.parametrize("rig", RIGS)
def test_the_engines_settle_samples_are_the_models_period_apart(tmp_path, rig):
    """On every simulated rig the logged settle samples of an encoder-rule scan are
    max(sample_s, one encoder read) apart, start to start, as the estimate times them."""
    from bench.scene.buscost import BusCost
    from bench.store.runlog import RunLog

    path = tmp_path / "small.toml"
    path.write_text(SMALL, encoding="utf-8")
    rig_cfg = load_rig(ROOT / "rigs" / f"{rig}.toml")
    res = run_scene(path, rig_cfg=rig_cfg, out_dir=tmp_path)
    assert res.status == "completed", res.reason
    log = RunLog(tmp_path / "runlog.sqlite")
    samples = log.samples(res.run_id)
    gaps = [b[2] - a[2] for a, b in zip(samples, samples[1:]) if a[:2] == b[:2]]
    period = max(EngineOptions().sample_s, BusCost(rig_cfg).encoder_read())
    assert len(gaps) > 20
    # the Zaber ids' digits and CAN's stuff bits move a read by a few µs (test_buscost SLACK)
    assert gaps == pytest.approx([period] * len(gaps), abs=25e-6), (period, sorted(gaps)[::10])
    # the settle's own bus time: the samples before each frame's reading, one encoder read
    # each, a part of settle_s and not of bus_s (each frame's reading is in bus_s)
    plan = make_plan(load_scene(path), rig_cfg)
    e, enc_s = plan.estimate, BusCost(rig_cfg).encoder_read()
    assert plan.estimated_duration_s == e.slew_s + e.settle_s + e.bus_s + e.overhead_s
    before = len(samples) - len({s[:2] for s in samples})
    assert before > 0 and 0.0 < e.settle_bus_s < e.settle_s
    assert abs(before * enc_s - e.settle_bus_s) <= 4 * e.settle_sd_s * enc_s / period + enc_s, \
        (before, e.settle_bus_s / enc_s, e.settle_sd_s / period)
