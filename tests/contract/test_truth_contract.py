"""The TruthSensor contract (drivers/base.py), run against every registered driver-and-fake pair."""
import pytest

from drivers.base import TruthReading, TruthSensor
from drivers.errors import DeviceError

TOL_RAD = 3e-6   # "within a few µrad" of the noise-free truth (sensor noise, output resolution)


def settle(plant, ns_steps, ew_steps):
    for role, steps in (("ns", ns_steps), ("ew", ew_steps)):
        plant.axes[role].enable()
        assert plant.axes[role].move_to(steps)
    while plant.axes["ns"].moving or plant.axes["ew"].moving:
        plant.clock.sleep(0.01)
    plant.clock.sleep(2.0)


def test_read_matches_the_true_line_of_sight(truth, plant):
    assert isinstance(truth, TruthSensor)
    plant.clock.sleep(2.0)
    r = truth.read()
    assert isinstance(r, TruthReading)
    assert isinstance(r.x, float) and isinstance(r.y, float)
    ew, ns = plant.truth(noise=False)
    assert r.x == pytest.approx(ew, abs=TOL_RAD)
    assert r.y == pytest.approx(ns, abs=TOL_RAD)


def test_read_follows_the_mirror(truth, plant):
    settle(plant, 200, -300)        # about 0.06-0.09° mechanical: inside an ELCOMAT's +-1000"
    r = truth.read()
    ew, ns = plant.truth(noise=False)
    assert abs(ew) > 1e-3 and abs(ns) > 1e-3      # the mirror really moved
    assert (r.x, r.y) == pytest.approx((ew, ns), abs=TOL_RAD)


def test_timestamps_come_from_the_clock_and_increase(truth, plant):
    plant.clock.sleep(1.0)
    t0 = plant.clock.now()
    r1 = truth.read()
    assert t0 <= r1.t <= plant.clock.now()
    plant.clock.sleep(0.05)
    r2 = truth.read()
    assert r2.t > r1.t


def test_use_after_close_raises_device_error_naming_the_device(truth):
    truth.close()
    with pytest.raises(DeviceError) as info:
        truth.read()
    assert truth.name and truth.name in str(info.value)
    truth.close()


def test_a_streaming_sensor_streams_and_a_single_read_follows(truth, plant):
    """``streams`` is honest: a sensor that says True streams readings stamped inside the
    time streamed, and answers single reads again after ``stop_stream``; one that says False
    refuses the stream methods."""
    if not truth.streams:
        with pytest.raises(NotImplementedError):
            truth.start_stream()
        return
    t0 = plant.clock.now()
    truth.start_stream()
    got = []
    for _ in range(20):
        plant.clock.sleep(0.025)
        got += truth.read_stream()
    truth.stop_stream()
    got += truth.read_stream()
    assert len(got) >= 5
    assert all(isinstance(r, TruthReading) and t0 <= r.t <= plant.clock.now() for r in got)
    assert [r.t for r in got] == sorted(r.t for r in got)
    ew, ns = plant.truth(noise=False)
    assert (got[-1].x, got[-1].y) == pytest.approx((ew, ns), abs=TOL_RAD)
    r = truth.read()
    assert (r.x, r.y) == pytest.approx((ew, ns), abs=TOL_RAD)


def test_a_splitting_sensor_measures_at_the_instant_it_was_given(truth, plant):
    """``splits`` is honest: a sensor that says True, its reading begun for an instant while
    the clock is moved past it (another line's work), measures the mirror at that instant
    and stamps it so; one that says False refuses the split methods."""
    if not truth.splits:
        with pytest.raises(NotImplementedError):
            truth.begin_read()
        return
    settle(plant, 200, -300)
    ax = plant.axes["ew"]
    ax.move_to(100)                              # moving: a later instant sees another angle
    plant.clock.sleep(0.02)
    at = plant.clock.now() + 0.003
    seen = []
    truth.begin_read(at)
    plant.clock.call_at(at, lambda: seen.append(plant.truth(noise=False)))
    plant.clock.sleep(0.01)
    r = truth.end_read()
    assert r.t == at and plant.clock.now() >= at + 0.01 - 1e-12
    assert (r.x, r.y) == pytest.approx(seen[0], abs=TOL_RAD)
    assert abs(plant.truth(noise=False)[0] - seen[0][0]) > 10 * TOL_RAD   # it moved on
