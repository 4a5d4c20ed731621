"""ElcomatSensor's continuous output (start_stream / read_stream / stop_stream) against the
ELCOMAT fake on a PTY and a SimClock, pyserial on the driver's side: timestamps against the
plant's motion, the line rate against the wire, stop, broken records, determinism."""
from __future__ import annotations

import math

import pytest

from drivers.autocollimator import ARCSEC, ElcomatSensor
from drivers.base import TruthSensor, drain_retries
from fakes.elcomat import ElcomatEmulator
from fakes.plant import Plant, PlantConfig
from timebase.clock import SimClock
from timebase.wire import serial_s

NOISE = 0.2e-6                      # the plant's truth noise, rad RMS per angle
QUANTUM = 0.001 * ARCSEC            # the instrument prints 0.001"
MOVE_STEPS = 60_000                 # the E/W axis, ~1.5 s at the cruise speed


def rig(seed=4, baud=9600, noise=NOISE, **emu):
    plant = Plant(PlantConfig(truth_noise_rad=noise), clock=SimClock(), seed=seed)
    emulator = ElcomatEmulator(plant, baudrate=baud, range_arcsec=None, **emu).start()
    sensor = ElcomatSensor.from_config({"port": emulator.address, "baudrate": baud, "timeout": 0.5},
                                       name="ac", clock=plant.clock)
    return plant, emulator, sensor


def sweep(plant, sensor, duration=1.0, step=0.005, twin_moves=None):
    """Move the E/W axis, stream through ``duration`` s of its cruise reading every ``step``
    s (the engine's sample period), stop; the readings and the clock times of the moves."""
    ax = plant.axes["ew"]
    ax.enable()
    t_move = plant.clock.now()
    ax.move_to(MOVE_STEPS)
    plant.clock.sleep(0.2)                      # through the acceleration
    sensor.start_stream()
    got, calls = [], []
    t_end = plant.clock.now() + duration
    while plant.clock.now() < t_end:
        plant.clock.sleep(step)
        batch = sensor.read_stream()
        calls.append((plant.clock.now(), batch))
        got += batch
    sensor.stop_stream()
    got += sensor.read_stream()                 # what came while the line went quiet
    return got, calls, t_move


def twin_truth(seed, t_move, times):
    """The same plant, the same commands at the same times, looked at (noise-free) at each
    of ``times``: the plant's angles at t (its physics is a function of commands and time)."""
    twin = Plant(PlantConfig(truth_noise_rad=0.0), clock=SimClock(), seed=seed)
    twin.clock.advance(t_move)
    ax = twin.axes["ew"]
    ax.enable()
    ax.move_to(MOVE_STEPS)
    out = []
    for t in times:
        twin.clock.advance(max(0.0, t - twin.clock.now()))
        out.append(twin.truth(noise=False))
    return out


def test_only_the_elcomat_streams():
    assert ElcomatSensor.streams is True
    assert TruthSensor.streams is False


def test_stream_timestamps_follow_the_plant():
    """A mirror moving at its cruise rate (about 0.4 rad/s optical): each record's angle is
    the plant's at the record's t, within the sensor's noise; 1 ms off would be ~400 µrad."""
    plant, emu, sensor = rig()
    with emu, sensor:
        got, _, t_move = sweep(plant, sensor)
    assert len(got) == 25                         # 1 s at 25 Hz
    ts = [r.t for r in got]
    assert ts == sorted(ts)
    ref = twin_truth(4, t_move, ts)
    tol = 6 * NOISE + QUANTUM
    for r, (ew, ns) in zip(got, ref):
        assert r.x == pytest.approx(ew, abs=tol) and r.y == pytest.approx(ns, abs=tol)
    late = twin_truth(4, t_move, [t + 1e-3 for t in ts])
    assert min(abs(a[0] - b[0]) for a, b in zip(late, ref)) > 100 * tol   # the test has teeth
    # the device's own rate: one record every 40 ms, its t the start of its bytes
    assert [round(b - a, 9) for a, b in zip(ts, ts[1:])] == [0.04] * 24


def test_read_stream_returns_the_records_of_the_time_slept():
    """After a sleep of 20 ms of rig time, read_stream returns the records whose last byte
    came in those 20 ms, and nothing later (250 Hz asked, at 115200 the wire allows it)."""
    plant, emu, sensor = rig(baud=115200, stream_hz=250.0)
    with emu, sensor:
        sensor.start_stream()
        t0 = plant.clock.now()
        for k in range(10):
            before = plant.clock.now()
            plant.clock.sleep(0.02)
            batch = sensor.read_stream()
            assert len(batch) == 5
            for r in batch:                       # sampled, and through the wire, in the window
                assert before - 0.004 <= r.t and r.t + serial_s(22, 115200) <= plant.clock.now() + 1e-12
        sensor.stop_stream()
        assert emu.records == 50 + len(sensor.read_stream())   # the rest came during the stop
        assert plant.clock.now() - t0 > 0.2


@pytest.mark.parametrize("baud,hz,expect", [(9600, 25.0, 50), (115200, 25.0, 50),
                                            (9600, 250.0, None)])
def test_lines_per_second_against_the_wire(baud, hz, expect):
    """2 s of stream. At the instrument's 25 Hz both baud rates give 50 records; asked for
    250 Hz, 9600 baud carries only what fits back to back (these 19-byte records: about 50
    a second)."""
    plant, emu, sensor = rig(baud=baud, stream_hz=hz, noise=0.0)
    with emu, sensor:
        sensor.start_stream()
        got = []
        for _ in range(400):
            plant.clock.sleep(0.005)
            got += sensor.read_stream()
        sensor.stop_stream()
    wire = [serial_s(len(f"3 003 {r.x / ARCSEC:.3f} {r.y / ARCSEC:.3f}\r"), baud) for r in got]
    if expect is not None:
        assert len(got) == expect
    else:
        assert 40 < len(got) / 2.0 < 1 / serial_s(18, baud)   # far below 250, below 18-byte records
        assert sum(wire) <= 2.0 + 0.01
        gaps = [b.t - a.t for a, b in zip(got, got[1:])]
        assert gaps == pytest.approx(wire[:-1], abs=1e-9)   # back to back: no idle line


def test_stop_stream_leaves_single_reads_working():
    plant, emu, sensor = rig(noise=0.0)
    with emu, sensor:
        sensor.start_stream()
        plant.clock.sleep(0.5)
        assert len(sensor.read_stream()) == 13      # started at 0, 40, ..., 480 ms
        sensor.stop_stream()
        assert emu.streaming is None and not sensor.streaming
        records = emu.records
        plant.clock.sleep(0.5)
        assert sensor.read_stream() == [] and emu.records == records   # the line is quiet
        r = sensor.read()
        ew, ns = plant.truth(noise=False)
        assert (r.x, r.y) == (pytest.approx(ew, abs=QUANTUM), pytest.approx(ns, abs=QUANTUM))
        sensor.start_stream()                                   # and it starts again
        plant.clock.sleep(0.09)                     # starts at 0, 40, 80 ms: two through
        assert len(sensor.read_stream()) == 2


def test_a_read_stops_a_stream_left_on():
    plant, emu, sensor = rig(noise=0.0)
    with emu, sensor:
        sensor.start_stream()
        plant.clock.sleep(0.1)
        r = sensor.read()
        assert emu.streaming is None and not sensor.streaming
        assert r.x == pytest.approx(plant.truth(noise=False)[0], abs=QUANTUM)


def test_broken_records_mid_stream_are_skipped_as_read_would_refuse_them():
    """An invalid status (no reflection) and a malformed record are skipped, each noted; the
    records around them come through with their times."""
    plant, emu, sensor = rig(noise=0.0)
    with emu, sensor:
        sensor.start_stream()
        plant.clock.sleep(0.1)
        first = sensor.read_stream()
        emu.faults.arm("exception")               # the next record: status 3 000
        plant.clock.sleep(0.1)
        emu.send(b"3 003 12.3.4 5.000\r")        # a broken line on the wire
        plant.clock.sleep(0.1)
        rest = sensor.read_stream()
        sensor.stop_stream()
    assert len(first) == 3 and len(rest) == 4     # 3 + 5 due, one invalid, one malformed extra
    assert sensor.stream_skipped == 2
    notes = drain_retries([sensor])
    assert any("no valid X and Y" in n for n in notes)
    assert any("malformed measurement" in n for n in notes)
    ts = [r.t for r in first + rest]
    assert [round(b - a, 9) for a, b in zip(ts, ts[1:])].count(0.08) == 1   # the gap of the invalid


def test_the_same_scan_gives_the_same_samples():
    runs = []
    for _ in range(2):
        plant, emu, sensor = rig(seed=9)
        with emu, sensor:
            got, calls, _ = sweep(plant, sensor, duration=0.6, step=0.005)
        runs.append((got, [(t, len(b)) for t, b in calls]))
    assert runs[0] == runs[1]
    assert len(runs[0][0]) == 15 and all(math.isfinite(r.t) for r in runs[0][0])


def test_streams_on_the_simulated_bench_at_the_shipped_rigs_baud_rate():
    """The simulated bench's ELCOMAT (the shipped rigs give it no params: 9600 baud) streams
    at the instrument's 25 a second."""
    from fakes.sim import SimulatedBench

    with SimulatedBench([{"role": "truth", "protocol": "elcomat", "baudrate": 9600}]) as sim:
        with ElcomatSensor.from_config({"port": sim.endpoints[0]["address"]}, name="ac",
                                       clock=sim.clock) as sensor:
            sensor.start_stream()
            got = []
            for _ in range(200):
                sim.clock.sleep(0.005)
                got += sensor.read_stream()
            sensor.stop_stream()
    assert len(got) == 25


def test_streams_on_a_real_clock():
    """On a real clock the records are stamped when they are read (late by at most the time
    between reads); the stream starts, runs at about the device's rate and stops."""
    from timebase.clock import RealClock

    clock = RealClock()
    plant = Plant(PlantConfig(truth_noise_rad=0.0), clock=clock, seed=1)
    with ElcomatEmulator(plant, range_arcsec=None).start() as emu, \
            ElcomatSensor.from_config({"port": emu.address}, name="ac", clock=clock) as sensor:
        t0 = clock.now()
        sensor.start_stream()
        got = []
        while clock.now() < t0 + 0.4:
            clock.sleep(0.01)
            got += sensor.read_stream()
        sensor.stop_stream()
        t1 = clock.now()
        assert emu.streaming is None
        assert sensor.read().x == pytest.approx(plant.truth(noise=False)[0], abs=QUANTUM)
    assert 6 <= len(got) <= 11                    # 25 a second, give or take the edges
    assert all(t0 <= r.t <= t1 for r in got)


def test_a_port_lost_mid_stream_is_raised_by_the_next_read_stream():
    """The fake closes its PTY as a record is due: the error, taken by the clock's watcher,
    comes out of the next read_stream as a DeviceDisconnected naming the device."""
    from drivers.errors import DeviceDisconnected

    plant, emu, sensor = rig(noise=0.0)
    with emu, sensor:
        sensor.start_stream()
        plant.clock.sleep(0.1)
        assert len(sensor.read_stream()) == 3
        emu.faults.arm("disconnect")
        with pytest.raises(DeviceDisconnected, match=r"^ac \[stream\]: port lost"):
            for _ in range(20):
                plant.clock.sleep(0.02)
                sensor.read_stream()
        assert not sensor.streaming
