"""ElcomatSensor's split reading (drivers/autocollimator_split.py) against the ELCOMAT fake:
the command sent at a chosen rig-clock instant measures the mirror then, while another line
moves the clock; the answer is collected with only what is left of its wire time."""
from __future__ import annotations

import time

import pytest

from drivers.autocollimator import ARCSEC, ElcomatSensor
from drivers.errors import DeviceDisconnected
from fakes.elcomat import ElcomatEmulator
from fakes.plant import Plant, PlantConfig
from timebase.clock import RealClock, SimClock
from timebase.wire import serial_s

from plant_moves import ring_ew

TOL = 6e-4 * ARCSEC      # the instrument prints 0.001"


@pytest.fixture
def plant():
    p = Plant(PlantConfig(truth_noise_rad=0.0), clock=SimClock(), seed=4)
    yield p
    p.close()


def _answer_s(r, baud=9600, latency=0.0):
    """The command's and the answer's wire time of reading ``r`` (its printed angles)."""
    body = len(f"4 003 {r.x / ARCSEC:.3f} {r.y / ARCSEC:.3f}\r")
    return serial_s(3 + body, baud) + latency


def _sensor(emu, plant, **kw):
    return ElcomatSensor.from_config({"port": emu.address, "timeout": 0.3, **kw}, name="ac",
                                     clock=plant.clock)


def test_the_command_sent_at_a_given_instant_measures_the_mirror_then(plant):
    ring_ew(plant)
    clock = plant.clock
    with ElcomatEmulator(plant, latency_s=0.002).start() as emu, _sensor(emu, plant, latency_s=0.002) as s:
        assert s.splits is True
        t0 = clock.now()
        at = t0 + 0.005
        seen = []
        s.begin_read(at)
        clock.call_at(at, lambda: seen.append(plant.truth(noise=False)))
        clock.sleep(0.010)                          # another line's work moves the clock
        r = s.end_read()
        ew, ns = seen[0]
        assert (r.x, r.y) == (pytest.approx(ew, abs=TOL), pytest.approx(ns, abs=TOL))
        assert abs(plant.truth(noise=False)[0] - ew) > 0.05 * ARCSEC   # the mirror moved on
        assert r.t == at                            # stamped with its measuring instant
        # the answer's wire time ran from `at`, beside the other line's 10 ms
        assert clock.now() == pytest.approx(at + _answer_s(r, latency=0.002), abs=1e-12)
        assert not clock.concurrent(emu.address)
        # a plain read afterwards: the emulator moves the clock itself again
        t1 = clock.now()
        r2 = s.read()
        assert clock.now() == pytest.approx(t1 + _answer_s(r2, latency=0.002), abs=1e-12)


def test_end_read_does_not_wait_when_the_other_line_took_longer(plant):
    clock = plant.clock
    with ElcomatEmulator(plant).start() as emu, _sensor(emu, plant) as s:
        t0 = clock.now()
        s.begin_read(t0 + 0.001)
        clock.sleep(0.100)                          # the answer came long ago
        r = s.end_read()
        assert clock.now() == t0 + 0.100 and r.t == t0 + 0.001


def test_end_read_before_the_instant_sends_the_command_then(plant):
    clock = plant.clock
    with ElcomatEmulator(plant).start() as emu, _sensor(emu, plant) as s:
        t0 = clock.now()
        s.begin_read(t0 + 0.004)
        r = s.end_read()                            # nobody moved the clock to `at`
        assert r.t == t0 + 0.004
        assert clock.now() == pytest.approx(t0 + 0.004 + _answer_s(r), abs=1e-12)


def test_a_lost_answer_is_waited_for_then_retried_one_after_the_other(plant):
    clock = plant.clock
    with ElcomatEmulator(plant).start() as emu, _sensor(emu, plant) as s:
        emu.faults.arm("no_answer")
        t0 = clock.now()
        at = t0 + 0.002
        s.begin_read(at)
        clock.sleep(0.005)
        w = time.monotonic()
        r = s.end_read()
        assert time.monotonic() - w >= 0.25         # the link's timeout (0.3 s), real time
        ew, ns = plant.truth(noise=False)
        assert (r.x, r.y) == (pytest.approx(ew, abs=TOL), pytest.approx(ns, abs=TOL))
        assert emu.requests == 2 and any("no answer" in n for n in s.retry_notes)
        # the clock ran until the longest answer could have ended (the command, 32 bytes),
        # stood through the timeout, and the retry is a plain read, the emulator's sleep
        assert clock.now() == pytest.approx(at + serial_s(3 + 32, 9600) + _answer_s(r), abs=1e-12)
        assert r.t == clock.now() and not clock.concurrent(emu.address)


def test_a_reading_begun_again_abandons_the_first(plant):
    clock = plant.clock
    with ElcomatEmulator(plant).start() as emu, _sensor(emu, plant) as s:
        t0 = clock.now()
        s.begin_read(t0 + 0.5)                      # never collected
        s.begin_read(t0 + 0.001)
        r = s.end_read()
        assert r.t == t0 + 0.001
        clock.sleep(1.0)                            # the first's instant passes: nothing sent
        assert emu.requests == 1
        with pytest.raises(RuntimeError, match="end_read without begin_read"):
            s.end_read()


def test_begin_read_on_a_closed_sensor_names_the_device(plant):
    with ElcomatEmulator(plant).start() as emu:
        s = _sensor(emu, plant)
        s.close()
        with pytest.raises(DeviceDisconnected, match="ac"):
            s.begin_read()


def test_on_a_real_clock_a_thread_sends_the_command_at_the_instant():
    clock = RealClock()
    p = Plant(PlantConfig(truth_noise_rad=0.0), clock=clock, seed=4)
    try:
        with ElcomatEmulator(p, baudrate=115200).start() as emu, \
                ElcomatSensor(emu.address, baudrate=115200, clock=clock, timeout=0.5) as s:
            at = clock.now() + 0.03
            s.begin_read(at)
            time.sleep(0.01)                        # the engine's other work
            r = s.end_read()
            assert at <= r.t < at + 0.02            # sent at `at` (a thread's wake-up late)
            ew, ns = p.truth(noise=False)             # the mirror at rest
            assert (r.x, r.y) == (pytest.approx(ew, abs=TOL), pytest.approx(ns, abs=TOL))
    finally:
        p.close()


def test_an_answer_later_than_the_timeout_is_taken_for_none_and_retried(plant):
    """A late answer (latency fault, real time) past the link's timeout: a port read would
    have given up on it, so end_read does, and the reading is asked again."""
    from fakes.faults import FaultInjector

    inj = FaultInjector(device="elcomat", seed=8, latency_s=0.35)
    with ElcomatEmulator(plant, faults=inj).start() as emu, _sensor(emu, plant) as s:
        inj.arm("latency")
        s.begin_read()
        r = s.end_read()
        ew, ns = plant.truth(noise=False)
        assert (r.x, r.y) == (pytest.approx(ew, abs=TOL), pytest.approx(ns, abs=TOL))
        assert emu.requests == 2 and any("no answer within 0.3 s" in n for n in s.retry_notes)
        inj.latency_s = 0.05                        # late but inside the timeout: absorbed
        inj.arm("latency")
        s.retry_notes.clear()
        s.begin_read()
        s.end_read()
        assert emu.requests == 3 and not s.retry_notes
