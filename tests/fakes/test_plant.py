"""The mechanism plant: profiles, backlash, lost steps, encoders, homing, limits, hidden geometry."""
import math
import statistics
import threading

import numpy as np
import pytest

from timebase.clock import SimClock, RealClock
from bench.model import Mirror
from fakes.plant import AxisConfig, HiddenErrors, Plant, PlantConfig, trapezoid


def quiet_plant(seed=1, **axis):
    """A plant with no hidden errors and no noise, axes configured with ``axis``."""
    axis.setdefault("encoder_noise_counts", 0.0)
    cfg = PlantConfig(ns=AxisConfig(**axis), ew=AxisConfig(**axis), hidden=HiddenErrors(),
                      truth_noise_rad=0.0)
    return Plant(cfg, clock=SimClock(), seed=seed)


def run_until_stopped(ax, dt=1e-3, limit=60.0):
    t0 = ax.clock.now()
    while ax.moving:
        ax.clock.sleep(dt)
        assert ax.clock.now() - t0 < limit, "axis never stopped"
    return ax.clock.now() - t0


def sample_profile(ax, dt=1e-4):
    """(t, position, velocity) sampled until the move ends."""
    out = []
    while ax.moving:
        out.append((ax.clock.now(), ax._x, ax.velocity))
        ax.clock.sleep(dt)
    return np.array(out)


def test_defaults_are_the_documented_numbers():
    c = AxisConfig()
    assert (c.steps_per_rev, c.gear_ratio, c.max_speed, c.accel) == (12800, 100, 40000, 400000)
    assert (c.pullout_speed, c.torque_accel, c.resonance_hz, c.damping) == (60000, 1200000, 120, 0.01)
    assert c.backlash_rad == 20e-6 and c.encoder_counts_per_rev == 2 ** 24
    assert c.steps_per_rad == pytest.approx(1_280_000 / (2 * math.pi), rel=1e-15)
    assert c.encoder_counts_per_rad == pytest.approx(2 ** 24 / (2 * math.pi), rel=1e-15)
    assert c.cycle_steps == 256
    p = Plant(seed=0)
    assert list(p.axes) == ["ns", "ew"] and p.config.mirror == "planar"


def test_long_move_is_a_trapezoid_ending_exactly_on_target():
    p = quiet_plant()
    ax = p.axes["ew"]
    ax.enable()
    assert ax.move_to(100_000)
    prof = sample_profile(ax)
    assert ax.position == 100_000 and ax.target == 100_000 and ax.velocity == 0.0
    vmax, acc = ax.config.max_speed, ax.config.accel
    assert prof[:, 2].max() == pytest.approx(vmax, rel=1e-12)
    duration = prof[-1, 0] - prof[0, 0]
    assert duration == pytest.approx(100_000 / vmax + vmax / acc, abs=2e-4)
    dv = np.diff(prof[:, 2]) / np.diff(prof[:, 0])
    assert np.abs(dv).max() <= acc * (1 + 1e-9)
    assert np.all(np.diff(prof[:, 1]) >= 0)   # never backs up


def test_short_move_is_triangular():
    p = quiet_plant()
    ax = p.axes["ns"]
    ax.enable()
    ax.move_to(1_000)            # too short to reach max speed: peak sqrt(a·d)
    prof = sample_profile(ax, dt=1e-5)
    assert prof[:, 2].max() == pytest.approx(math.sqrt(400_000 * 1_000), rel=1e-3)
    assert ax.position == 1_000


def test_retarget_mid_move_reverses_smoothly():
    p = quiet_plant()
    ax = p.axes["ns"]
    ax.enable()
    ax.move_to(80_000)
    p.clock.sleep(0.5)
    v_before = ax.velocity
    assert v_before == pytest.approx(40_000)
    ax.move_to(-10_000)
    prof = sample_profile(ax)
    assert prof[0, 2] == pytest.approx(v_before)       # no velocity jump at the re-target
    dv = np.diff(prof[:, 2]) / np.diff(prof[:, 0])
    assert np.abs(dv).max() <= ax.config.accel * (1 + 1e-9)
    assert prof[:, 2].min() == pytest.approx(-40_000, rel=1e-9)
    assert ax.position == -10_000


def test_retarget_to_a_point_it_would_overshoot():
    p = quiet_plant()
    ax = p.axes["ew"]
    ax.enable()
    ax.move_to(60_000)
    p.clock.sleep(0.3)
    x_now = ax.position
    ax.move_to(x_now + 100)       # cannot stop in 100 steps from 40 000 steps/s
    run_until_stopped(ax)
    assert ax.position == x_now + 100


def test_stop_decelerates_to_rest_on_a_whole_step():
    p = quiet_plant()
    ax = p.axes["ns"]
    ax.enable()
    assert ax.move_to(100_000)
    p.clock.sleep(0.3)
    v0 = ax.velocity         # advances the state
    x0 = ax._x
    ax.stop()
    t = run_until_stopped(ax, dt=1e-4)
    natural = x0 + v0 ** 2 / (2 * ax.config.accel)          # 2000 steps
    assert natural <= ax.position < natural + 1
    assert t == pytest.approx(v0 / ax.config.accel, abs=2e-4)
    assert ax.velocity == 0.0 and ax.target == ax.position
    assert ax.fault is None


def test_backlash_dead_band_shows_on_reversal():
    p = quiet_plant(resonance_hz=500.0, damping=0.2)
    ax = p.axes["ns"]
    ax.enable()
    ax.move_to(1_000); run_until_stopped(ax); p.clock.sleep(0.5)
    from_below = ax.angle()
    ax.move_to(2_000); run_until_stopped(ax)
    ax.move_to(1_000); run_until_stopped(ax); p.clock.sleep(0.5)
    from_above = ax.angle()
    assert from_above - from_below == pytest.approx(ax.config.backlash_rad, abs=1e-12)
    spr = ax.config.steps_per_rad
    assert from_below == pytest.approx(1_000 / spr - 10e-6, abs=1e-12)


def test_backlash_hides_small_reversals():
    p = quiet_plant(resonance_hz=500.0, damping=0.2)
    ax = p.axes["ew"]
    ax.enable()
    ax.move_to(500); run_until_stopped(ax); p.clock.sleep(0.5)
    a0 = ax.angle()
    ax.move_to(497); run_until_stopped(ax); p.clock.sleep(0.5)   # 3 steps = 14.7 µrad < 20 µrad
    assert ax.angle() == pytest.approx(a0, abs=1e-12)


def test_within_limits_no_steps_are_lost():
    p = quiet_plant()
    ax = p.axes["ns"]
    ax.enable()
    for target in (90_000, -50_000, 3_333, 0):
        ax.move_to(target)
        run_until_stopped(ax)
    assert ax.lost_steps == 0.0
    assert ax.rotor_steps() == pytest.approx(0.0, abs=1e-6)


def test_overspeed_loses_whole_electrical_cycles():
    p = quiet_plant()
    ax = p.axes["ns"]
    ax.enable()
    ax.config.max_speed = 90_000.0          # above the 60 000 steps/s pull-out speed
    ax.move_to(100_000)
    run_until_stopped(ax)
    assert ax.position == 100_000           # the drive believes it got there ...
    lost = ax.position - ax.rotor_steps()   # ... the rotor did not
    assert lost > 10_000
    assert lost == pytest.approx(round(lost / 256) * 256, abs=1e-6)
    spr = ax.config.steps_per_rad
    assert ax.angle() == pytest.approx((100_000 - lost) / spr, abs=2e-5)


def test_over_acceleration_loses_steps():
    p = quiet_plant()
    ax = p.axes["ew"]
    ax.enable()
    ax.config.accel = 3_000_000.0          # above the 1.2e6 steps/s² torque limit
    ax.move_to(20_000)
    run_until_stopped(ax)
    assert ax.position - ax.rotor_steps() >= 256


def test_encoder_reads_angle_with_resolution_offset_and_noise():
    cfg = PlantConfig(hidden=HiddenErrors(ns_encoder_zero=30e-6), truth_noise_rad=0.0)
    p = Plant(cfg, clock=SimClock(), seed=5)
    ax = p.axes["ns"]
    ax.enable()
    ax.move_to(40_000)
    run_until_stopped(ax)
    p.clock.sleep(1.0)
    cpr = ax.config.encoder_counts_per_rad
    expected = (ax.angle() + 30e-6) * cpr
    samples = [ax.encoder_counts() for _ in range(4000)]
    assert all(isinstance(s, int) for s in samples)
    assert statistics.fmean(samples) == pytest.approx(expected, abs=0.1)
    assert statistics.pstdev(samples) == pytest.approx(math.hypot(1.3, 1 / math.sqrt(12)), rel=0.06)


def test_encoder_is_signed_for_negative_angles():
    p = quiet_plant()
    ax = p.axes["ew"]
    ax.enable()
    ax.move_to(-20_000)
    run_until_stopped(ax)
    p.clock.sleep(2.0)
    c = ax.encoder_counts()
    assert c < 0
    assert c == round(ax.angle() * ax.config.encoder_counts_per_rad)


def test_same_seed_same_numbers_other_seed_other_numbers():
    def run(seed):
        p = Plant(seed=seed)
        ns = p.axes["ns"]
        ns.enable()
        ns.move_to(12_345)
        p.clock.sleep(0.2)
        return [ns.encoder_counts() for _ in range(5)] + list(p.truth()) + [p.hidden.normal_tilt[0]]
    assert run(7) == run(7)
    assert run(7) != run(8)


def test_hidden_errors_drawn_of_order_tens_of_microradians():
    for seed in range(20):
        h = HiddenErrors.draw(seed)
        mags = [abs(h.ns_zero), abs(h.ew_zero), abs(h.ns_encoder_zero), abs(h.ew_encoder_zero),
                *map(abs, h.outer_axis_tilt + h.inner_axis_tilt + h.normal_tilt)]
        assert all(10e-6 <= m <= 50e-6 for m in mags)


def test_home_finds_the_switch_after_lost_steps():
    cfg = PlantConfig(hidden=HiddenErrors(ns_zero=40e-6), truth_noise_rad=0.0)
    p = Plant(cfg, clock=SimClock(), seed=2)
    ax = p.axes["ns"]
    ax.enable()
    ax.move_to(30_000)
    p.clock.sleep(0.3)
    ax.inject_stall()
    assert ax.fault == "stall" and not ax.moving and ax.velocity == 0.0
    assert ax.move_to(0) is False            # a stall blocks moves until acknowledged
    assert abs(ax.position - ax.rotor_steps()) >= 256
    ax.clear_fault()
    assert ax.home()
    assert ax.moving and not ax.homed
    run_until_stopped(ax)
    assert ax.position == 0 and ax.homed and ax.target == 0
    assert ax.rotor_steps() == pytest.approx(0.0, abs=1e-9)
    p.clock.sleep(2.0)
    # final approach is positive, so the shaft trails by half the dead band
    assert ax.angle() == pytest.approx(40e-6 - 10e-6, abs=1e-9)


def test_home_from_below_and_above_land_on_the_same_angle():
    p = quiet_plant()
    ax = p.axes["ew"]
    ax.enable()
    angles = []
    for start in (-5_000, 5_000):
        ax.move_to(start); run_until_stopped(ax)
        ax.home(); run_until_stopped(ax); p.clock.sleep(2.0)
        angles.append(ax.angle())
    assert angles[0] == pytest.approx(angles[1], abs=1e-12)


def test_disabled_axis_refuses_and_enable_clears():
    p = quiet_plant()
    ax = p.axes["ns"]
    assert not ax.enabled
    assert ax.move_to(100) is False
    assert ax.fault == "disabled" and not ax.moving
    ax.enable()
    assert ax.fault is None
    assert ax.move_to(100)
    p.clock.sleep(0.01)
    ax.disable()                 # de-energised mid-move: stops where it is
    assert not ax.moving and not ax.enabled
    pos = ax.position
    p.clock.sleep(1.0)
    assert ax.position == pos and 0 < pos < 100


def test_soft_limit_rejects_without_blocking():
    p = quiet_plant()
    ax = p.axes["ns"]
    ax.enable()
    assert ax.move_to(ax.config.soft_max_steps + 1) is False
    assert ax.fault == "soft_limit" and not ax.moving
    assert ax.move_to(1_000)
    assert ax.fault is None


def test_hard_limit_quick_stops_and_latches():
    p = quiet_plant(soft_min_steps=-200_000, soft_max_steps=200_000)
    ax = p.axes["ns"]
    ax.enable()
    lim = ax.config.hard_limit_rad
    ax.move_to(150_000)          # 42°: beyond the 30° hard limit
    run_until_stopped(ax)
    assert ax.fault == "limit"
    spr = ax.config.steps_per_rad
    overtravel = 40_000 ** 2 / (2 * ax.config.quickstop_accel)   # 667 steps
    assert ax.position == pytest.approx(lim * spr + overtravel, abs=2)
    assert ax.move_to(0) is False
    ax.clear_fault()
    assert ax.move_to(0)
    run_until_stopped(ax)
    assert ax.position == 0 and ax.fault is None


def test_truth_without_hidden_errors_is_the_nominal_model():
    p = quiet_plant()
    for name in ("ns", "ew"):
        p.axes[name].enable()
    p.axes["ns"].move_to(17_000)
    p.axes["ew"].move_to(-9_000)
    run_until_stopped(p.axes["ns"]); run_until_stopped(p.axes["ew"]); p.clock.sleep(3.0)
    spr = p.axes["ns"].config.steps_per_rad
    beta = 17_000 / spr - 10e-6             # backlash: both approached from their move side
    alpha = -9_000 / spr + 10e-6
    ew, ns = p.truth()
    ref = Mirror.planar().forward(beta, alpha)
    assert (ew, ns) == pytest.approx((float(ref.ew), float(ref.ns)), abs=1e-12)


def test_truth_uses_the_perturbed_gimbal():
    hidden = HiddenErrors(outer_axis_tilt=(30e-6, -20e-6), inner_axis_tilt=(15e-6, 40e-6),
                          normal_tilt=(-25e-6, 35e-6))
    ax = AxisConfig(backlash_rad=0.0)
    p = Plant(PlantConfig(ns=ax, ew=ax, mirror="x45", hidden=hidden, truth_noise_rad=0.0))
    ref = Mirror.x45().perturbed(outer_tilt=hidden.outer_axis_tilt, inner_tilt=hidden.inner_axis_tilt,
                                 normal_tilt=hidden.normal_tilt).forward(0.0, 0.0)
    assert p.truth() == pytest.approx((float(ref.ew), float(ref.ns)), abs=1e-15)
    assert 10e-6 < math.hypot(*p.truth()) < 200e-6


def test_hidden_errors_show_only_in_truth():
    nominal = quiet_plant()
    hidden = HiddenErrors.draw(11)
    cfg = PlantConfig(hidden=hidden, truth_noise_rad=0.0,
                      ns=AxisConfig(encoder_noise_counts=0.0), ew=AxisConfig(encoder_noise_counts=0.0))
    real = Plant(cfg, clock=SimClock(), seed=11)
    for p in (nominal, real):
        for ax in p.axes.values():
            ax.enable()
            ax.move_to(20_000)
        for ax in p.axes.values():
            run_until_stopped(ax)
        p.clock.sleep(3.0)
    assert real.axes["ns"].position == nominal.axes["ns"].position == 20_000
    d = np.subtract(real.truth(), nominal.truth())
    assert 5e-6 < np.hypot(*d) < 500e-6
    d_enc = real.axes["ns"].encoder_angle() - nominal.axes["ns"].encoder_angle()
    assert d_enc == pytest.approx(hidden.ns_zero + hidden.ns_encoder_zero, abs=1e-12)


def test_truth_noise_is_seeded_gaussian():
    cfg = PlantConfig(truth_noise_rad=0.5e-6, hidden=HiddenErrors())
    p = Plant(cfg, clock=SimClock(), seed=4)
    clean = p.truth(noise=False)
    xs = np.array([p.truth() for _ in range(3000)]) - clean
    assert np.std(xs[:, 0]) == pytest.approx(0.5e-6, rel=0.08)
    assert abs(np.mean(xs[:, 1])) < 0.05e-6


@pytest.mark.parametrize("mirror", ["planar", "y45", "x45"])
def test_mirror_modes(mirror):
    ax = AxisConfig(backlash_rad=0.0)
    p = Plant(PlantConfig(ns=ax, ew=ax, mirror=mirror, hidden=HiddenErrors(), truth_noise_rad=0.0))
    assert p.truth() == pytest.approx((0.0, 0.0), abs=1e-12)
    with pytest.raises(ValueError, match="mirror"):
        PlantConfig(mirror="z45")


def test_trapezoid_phases_cover_the_distance():
    for x0, v0, xt in [(0, 0, 1e5), (0, 3e4, -2e4), (0, -4e4, 5e4), (0, 5e4, 1e5), (0, 0, -7)]:
        x, v = float(x0), float(v0)
        for dur, a in trapezoid(x0, v0, xt, 40_000.0, 400_000.0):
            x += v * dur + 0.5 * a * dur * dur
            v += a * dur
        assert x == pytest.approx(xt, abs=1e-6) and v == pytest.approx(0.0, abs=1e-6)


def test_thread_safe_under_concurrent_access_on_the_wall_clock():
    p = Plant(PlantConfig(), clock=RealClock(), seed=1)
    ax = p.axes["ew"]
    ax.enable()
    ax.move_to(400)               # about 63 ms of real time
    errors = []

    def reader():
        try:
            for _ in range(300):
                ax.encoder_counts(); ax.position; p.truth()
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=reader) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    while ax.moving:
        p.clock.sleep(0.005)
    assert ax.position == 400
    p.close()


def test_axes_own_their_config_and_reject_unusable_speeds():
    shared = AxisConfig()
    p = Plant(PlantConfig(ns=shared, ew=shared), seed=0)
    p.axes["ns"].config.max_speed = 1_000.0
    assert p.axes["ew"].config.max_speed == 40_000.0
    ax = p.axes["ew"]
    ax.enable()
    ax.config.accel = 0.0
    with pytest.raises(ValueError, match="plant axis ew: config.accel must be > 0"):
        ax.move_to(10)
    assert not ax.moving


def test_hard_limit_trips_at_once_when_driving_further_out():
    p = quiet_plant(soft_min_steps=-200_000, soft_max_steps=200_000)
    ax = p.axes["ew"]
    ax.enable()
    ax.move_to(150_000)
    run_until_stopped(ax)
    stopped_at = ax.position
    ax.clear_fault()
    assert ax.move_to(160_000)           # accepted by the drive, stopped by the limit switch
    assert ax.fault == "limit" and not ax.moving
    assert ax.position == stopped_at and ax.target == stopped_at
    ax.clear_fault()
    assert ax.move_to(100_000)           # moving back inside is allowed
    run_until_stopped(ax)
    assert ax.position == 100_000 and ax.fault is None


@pytest.mark.parametrize("mirror", ["planar", "y45", "x45"])
def test_truth_equals_the_model_forward_over_the_range(mirror):
    hidden = HiddenErrors.draw(21)
    p = Plant(PlantConfig(mirror=mirror, hidden=hidden, truth_noise_rad=0.0), seed=21)
    model = Mirror.named(mirror).perturbed(outer_tilt=hidden.outer_axis_tilt,
                                           inner_tilt=hidden.inner_axis_tilt,
                                           normal_tilt=hidden.normal_tilt)
    for ns_steps, ew_steps in [(0, 0), (50_000, -20_000), (-90_000, 70_000), (3, -100_000)]:
        for role, steps in (("ns", ns_steps), ("ew", ew_steps)):
            p.axes[role].enable()
            p.axes[role].move_to(steps)
        run_until_stopped(p.axes["ns"]); run_until_stopped(p.axes["ew"])
        p.clock.sleep(0.3)
        ref = model.forward(p.axes["ns"].angle(), p.axes["ew"].angle())
        assert p.truth() == pytest.approx((float(ref.ew), float(ref.ns)), abs=1e-14)


def test_mirror_rings_at_its_resonance_after_a_move():
    p = quiet_plant(backlash_rad=0.0)
    ax = p.axes["ns"]
    ax.enable()
    ax.move_to(20_000)
    run_until_stopped(ax)
    spr = ax.config.steps_per_rad
    dt = 1e-4
    t, th = [], []
    for k in range(5000):           # 0.5 s sampled at 10 kHz
        p.clock.sleep(dt)
        t.append(k * dt)
        th.append(ax.angle() - 20_000 / spr)
    th = np.array(th)
    # the deceleration step of 1.96 rad/s² leaves µrad ringing: a / ω² = 3.4 µrad
    assert 0.5e-6 < np.abs(th[:100]).max() < 7e-6
    ups = np.nonzero((th[:-1] < 0) & (th[1:] >= 0))[0]
    freq = (len(ups) - 1) / ((ups[-1] - ups[0]) * dt)
    r = ax.config
    assert freq == pytest.approx(r.resonance_hz * math.sqrt(1 - r.damping ** 2), rel=2e-3)
    env0 = np.abs(th[:200]).max()
    env1 = np.abs(th[2500:2700]).max()
    decay = math.exp(-r.damping * 2 * math.pi * r.resonance_hz * 0.25)
    assert env1 / env0 == pytest.approx(decay, rel=0.05)


def test_home_cut_short_by_the_hard_limit_is_not_homed():
    p = quiet_plant()
    ax = p.axes["ns"]
    ax.enable()
    soft_max = ax.config.soft_max_steps
    ax.move_to(soft_max)
    while ax.position < soft_max - 8_000:
        p.clock.sleep(1e-3)
    ax.config.accel = 50_000.0     # the reversal toward the switch now runs past the hard limit
    assert ax.home()
    run_until_stopped(ax)
    assert ax.fault == "limit" and not ax.homed
    lim_steps = ax.config.hard_limit_rad * ax.config.steps_per_rad
    assert ax.position > lim_steps and ax.target == ax.position
    assert ax.rotor_steps() == pytest.approx(ax.position, abs=1e-6)   # the counter was not zeroed


def test_move_at_its_own_speed_and_acceleration_leaves_the_config_alone():
    p = quiet_plant()
    ax = p.axes["ns"]
    ax.enable()
    assert ax.move_to(60_000, speed=10_000.0, accel=100_000.0)
    p.clock.sleep(0.01)
    assert ax.velocity == pytest.approx(1_000.0)         # 0.01 s at 100 000 steps/s²
    p.clock.sleep(0.5)
    assert ax.velocity == pytest.approx(10_000.0)
    assert ax.move_to(80_000, speed=20_000.0)             # re-target: up from 10 000 at once
    p.clock.sleep(0.01)
    assert ax.velocity == pytest.approx(10_000.0 + 0.01 * ax.config.accel)
    assert (ax.config.max_speed, ax.config.accel) == (40_000.0, 400_000.0)
    run_until_stopped(ax)
    assert ax.position == 80_000
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="plant axis ns: move speed must be > 0"):
            ax.move_to(0, speed=bad)
        with pytest.raises(ValueError, match="plant axis ns: move accel must be > 0"):
            ax.move_to(0, accel=bad)
    assert not ax.moving and ax.position == 80_000


def test_a_command_at_a_time_acts_then_whether_the_clock_has_passed_it_or_not():
    """Plant.at(t): a move commanded inside acts at t, so the profile is the same whether the
    clock already stands past t (commanded late) or before it (early), and equal to the move
    commanded at t itself; an axis looked at after t cannot go back, and acts at its time."""
    def run(mode):
        p = quiet_plant()
        ns = p.axes["ns"]
        ns.enable()
        t = p.clock.now() + 0.01
        if mode == "at t":
            p.clock.sleep(t - p.clock.now())
            ns.move_to(8_000)
        else:
            if mode == "late":
                p.clock.sleep(0.03)
            with p.at(t):
                ns.move_to(8_000)
            assert p.at_time is None
        p.clock.sleep(0.05 - (p.clock.now() - t) + 0.01)
        return ns.position, ns.angle(), ns.moving
    ref = run("at t")
    assert run("late") == ref and run("early") == ref

    def looked_at_after(use_at):
        p = quiet_plant()
        ns = p.axes["ns"]
        ns.enable()
        t = p.clock.now()
        p.clock.sleep(0.02)
        assert ns.position == 0                  # looked at 0.02 s after t
        if use_at:
            with p.at(t):
                ns.move_to(8_000)
        else:
            ns.move_to(8_000)
        p.clock.sleep(0.01)
        return ns.position, ns.angle()
    assert looked_at_after(True) == looked_at_after(False)   # acts at 0.02, not at t
    assert looked_at_after(True)[0] > 0
