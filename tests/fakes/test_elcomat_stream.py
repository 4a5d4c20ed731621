"""The ELCOMAT fake's continuous output (A / R / s) and its wire time on the plant clock,
judged by pyserial as the client (fakes/elcomat.py clauses 5-11 and 15)."""
from __future__ import annotations

import re
import time

import pytest
import serial

from fakes.elcomat import ARCSEC, ElcomatEmulator
from fakes.plant import Plant, PlantConfig
from fakes.sim import SimulatedBench
from timebase.clock import SimClock
from timebase.wire import serial_s

from plant_moves import ring_ew

RECORD = re.compile(rb"^([1-4]) ([01]0[0-3]) (-?\d+\.\d{3}) (-?\d+\.\d{3})\r$")


@pytest.fixture
def plant():
    p = Plant(PlantConfig(truth_noise_rad=0.0), clock=SimClock(), seed=2)
    yield p
    p.close()


def until(probe, timeout=2.0):
    """Wait (real time) until the emulator's thread has acted on what was written."""
    t_end = time.monotonic() + timeout
    while not probe():
        assert time.monotonic() < t_end, "the emulator did not act in time"
        time.sleep(0.001)


def records(port, quiet=0.3) -> list[bytes]:
    """Every record the port receives until it stays quiet for ``quiet`` s."""
    out = []
    port.timeout = quiet
    while True:
        line = port.read_until(b"\r")
        if not line:
            return out
        assert line.endswith(b"\r"), line
        out.append(line)


def start(port, emu, cmd=b"A"):
    port.write(cmd + b"\n")                      # as the EPICS drivers send it (output EOS LF)
    emu.clock.settle()                           # no answer: wait until the emulator acted
    assert emu.streaming is not None


def test_stream_absolute_one_record_per_period(plant):
    with ElcomatEmulator(plant, baudrate=115200).start() as emu, serial.Serial(emu.address) as port:
        start(port, emu)
        assert records(port) == []                # the clock stands still: nothing is due yet
        plant.clock.advance(0.99)                 # 25 Hz, each record ~1.7 ms on the line
        got = records(port)
        assert len(got) == 25                     # starts at 0, 40, ..., 960 ms
        ew, ns = plant.truth(noise=False)
        for rec in got:
            kind, status, x, y = RECORD.match(rec).groups()
            assert (kind, status) == (b"3", b"003")
            assert float(x) == pytest.approx(ew / ARCSEC, abs=6e-4)
            assert float(y) == pytest.approx(ns / ARCSEC, abs=6e-4)
        plant.clock.advance(0.4)
        assert len(records(port)) == 10
        assert emu.records == 35 and emu.requests == 0


def test_stream_is_wire_limited(plant):
    """At a device rate above what 9600 baud carries, the records go back to back."""
    with ElcomatEmulator(plant, stream_hz=250.0).start() as emu, serial.Serial(emu.address) as port:
        start(port, emu)
        plant.clock.advance(0.5)
        got = records(port)
        wire = [serial_s(len(r), 9600) for r in got]
        assert 1 <= len(got) < 0.5 * 250 / 4      # a small part of the 250 Hz the rate allows
        assert sum(wire) <= 0.5 < sum(wire) + wire[-1]   # back to back: as many as fit


@pytest.mark.parametrize("baud", [9600, 115200])
def test_stream_rate_at_the_shipped_baud_rates(plant, baud):
    """The instrument's own rate (25 Hz, clause 11) is the limit at 9600 (the shipped rigs'
    rate, whose line alone would carry about 42 records a second) and at 115200."""
    with ElcomatEmulator(plant, baudrate=baud).start() as emu, serial.Serial(emu.address) as port:
        start(port, emu)
        plant.clock.advance(2.0 - 1e-9)
        got = records(port)
        assert len(got) == 50                     # starts at 0, 40, ..., 1960 ms
        assert 1 / serial_s(max(len(r) for r in got), 9600) > 40   # the line alone: more


def test_stream_relative_uses_the_zero(plant):
    with ElcomatEmulator(plant, baudrate=115200).start() as emu, serial.Serial(emu.address) as port:
        ew, ns = plant.truth(noise=False)
        emu.zero = (ew / ARCSEC - 1.5, ns / ARCSEC + 2.25)
        start(port, emu, b"R")
        plant.clock.advance(0.1)
        got = records(port)
        assert len(got) == 3
        for rec in got:
            kind, status, x, y = RECORD.match(rec).groups()
            assert (kind, status) == (b"1", b"103")
            assert (float(x), float(y)) == (pytest.approx(1.5, abs=1e-3), pytest.approx(-2.25, abs=1e-3))


def test_stop_ends_the_stream(plant):
    with ElcomatEmulator(plant, baudrate=115200).start() as emu, serial.Serial(emu.address) as port:
        start(port, emu)
        plant.clock.advance(0.1)
        assert len(records(port)) == 3
        port.write(b"s\n")
        until(lambda: emu.streaming is None)
        plant.clock.advance(0.1)
        assert records(port) == []


def test_single_measurement_stops_the_stream(plant):
    with ElcomatEmulator(plant, baudrate=115200).start() as emu, serial.Serial(emu.address) as port:
        start(port, emu)
        plant.clock.advance(0.1)
        assert len(records(port)) == 3
        port.write(b"a\r\n")
        port.timeout = 1.0
        assert port.read_until(b"\r").startswith(b"4 003 ")
        assert emu.streaming is None
        plant.clock.advance(0.1)
        assert records(port) == []


def test_device_data_while_streaming_leaves_the_stream_on(plant):
    with ElcomatEmulator(plant, baudrate=115200).start() as emu, serial.Serial(emu.address) as port:
        start(port, emu)
        port.write(b"d\n")
        port.timeout = 1.0
        line = port.read_until(b"\r")
        while line.startswith(b"3 003 "):         # the first record, on the wire meanwhile
            line = port.read_until(b"\r")
        assert line == b"8 1300 12 1 2019 300\r"
        assert emu.streaming is not None
        plant.clock.advance(0.1)
        assert len(records(port)) >= 2


def test_switching_the_stream_mode(plant):
    with ElcomatEmulator(plant, baudrate=115200).start() as emu, serial.Serial(emu.address) as port:
        start(port, emu, b"A")
        port.write(b"R\n")
        emu.clock.settle()
        assert emu.streaming == (1, True)
        plant.clock.advance(0.1)
        assert {r[:5] for r in records(port)} == {b"1 103"}


def test_stream_record_faults(plant):
    with ElcomatEmulator(plant, baudrate=115200, seed=3).start() as emu, serial.Serial(emu.address) as port:
        emu.faults.arm("exception")
        start(port, emu)
        plant.clock.advance(0.1)
        got = records(port)
        assert [r[:5] for r in got] == [b"3 000", b"3 003", b"3 003"]   # the first: none valid
        emu.faults.arm("no_answer")
        plant.clock.advance(0.08)
        assert len(records(port)) == 1            # two were due, one swallowed


# -- wire time on the plant clock (clause 15) --------------------------------------------------
@pytest.mark.parametrize("baud,latency", [(9600, 0.0), (115200, 0.0), (19200, 0.016)])
@pytest.mark.parametrize("cmd,head", [(b"a", b"4 003 "), (b"r", b"2 103 "), (b"d", b"8 ")])
def test_clock_advance_of_one_transaction(plant, baud, latency, cmd, head):
    with ElcomatEmulator(plant, baudrate=baud, latency_s=latency).start() as emu, \
            serial.Serial(emu.address, timeout=1.0) as port:
        t0 = plant.clock.now()
        port.write(cmd + b"\r\n")
        answer = port.read_until(b"\r")
        assert answer.startswith(head)
        t = t0 + serial_s(3, baud)                # the command and its CR LF
        if latency:
            t += latency                          # the link's latency, once per transaction
        t += serial_s(len(answer), baud)          # the answer and its CR
        assert plant.clock.now() == t


def test_clock_advance_of_commands_without_answer(plant):
    with ElcomatEmulator(plant, latency_s=0.5).start() as emu, serial.Serial(emu.address) as port:
        port.write(b"s\r")
        until(lambda: plant.clock.now() > 0)
        assert plant.clock.now() == serial_s(2, 9600)    # no answer: no latency either
        port.write(b"x\n")                              # unknown: its bytes were on the line
        until(lambda: plant.clock.now() > serial_s(2, 9600))
        assert plant.clock.now() == serial_s(2, 9600) + serial_s(2, 9600)


def test_simulated_bench_takes_baudrate_and_latency_from_the_device():
    devices = [{"role": "truth", "protocol": "elcomat", "baudrate": 19200, "latency_s": 0.004}]
    with SimulatedBench(devices) as sim, serial.Serial(sim.endpoints[0]["address"], timeout=1.0) as port:
        t0 = sim.clock.now()
        port.write(b"a\r\n")
        answer = port.read_until(b"\r")
        assert answer.startswith(b"4 003 ")
        assert sim.clock.now() == t0 + serial_s(3, 19200) + 0.004 + serial_s(len(answer), 19200)


def test_the_driver_reads_through_a_stream_left_on(plant):
    """A stream another client left running: the driver's flush drops what is queued, its
    ``a`` stops the stream, a record still in flight (if the fake's poll sent one after the
    flush) is refused, type 3 not 4, and the query retried: the reading is right and the
    instrument is quiet afterwards."""
    from drivers.autocollimator import ElcomatSensor

    with ElcomatEmulator(plant, baudrate=115200).start() as emu:
        with serial.Serial(emu.address) as other:
            start(other, emu)
        plant.clock.advance(0.5)                  # a dozen records due, nobody reading
        assert emu.records == 13                  # written as the clock passed their ends
        plant.clock.advance(0.05)                 # and more due when the driver asks
        with ElcomatSensor.from_config({"port": emu.address, "baudrate": 115200, "timeout": 0.5,
                                        "retries": 2}, name="ac", clock=plant.clock) as s:
            r = s.read()
            ew, ns = plant.truth(noise=False)
            assert (r.x, r.y) == (pytest.approx(ew, abs=1e-3 * ARCSEC), pytest.approx(ns, abs=1e-3 * ARCSEC))
            assert emu.streaming is None


def test_a_reading_is_the_plant_as_the_command_began(plant):
    """Clause 17: the answer measures the plant as the command began to arrive, not after
    its bytes, the latency and the answer went by (a ringing mirror shows the difference)."""
    with ElcomatEmulator(plant, latency_s=0.05).start() as emu, \
            serial.Serial(emu.address, timeout=1.0) as port:
        ring_ew(plant)
        before = plant.truth(noise=False)[0] / ARCSEC
        port.write(b"a\r\n")
        x = float(port.read_until(b"\r").split()[2])
        after = plant.truth(noise=False)[0] / ARCSEC
        assert abs(after - before) > 0.05                # it moved meanwhile
        assert x == pytest.approx(before, abs=6e-4)


# -- a client reading another line meanwhile (clause 18) ---------------------------------------
def test_a_concurrent_answer_leaves_the_clock_to_the_client(plant):
    """On a port marked concurrent the emulator does not move the clock: the answer is
    written when the client's clock reaches the end of the command's bytes, the latency and
    the answer's bytes (the same instant as clause 15's sleep), measuring the plant as the
    command began (clause 17)."""
    with ElcomatEmulator(plant, latency_s=0.004).start() as emu, \
            serial.Serial(emu.address, timeout=0.2) as port:
        ring_ew(plant)
        clock = plant.clock
        clock.set_concurrent(emu.address, True)
        t0 = clock.now()
        before = plant.truth(noise=False)[0] / ARCSEC
        port.write(b"a\r\n")
        clock.settle(emu.address)
        assert clock.now() == t0 and emu.requests == 1 and port.in_waiting == 0
        body = len(f"4 003 {before:.3f} {plant.truth(noise=False)[1] / ARCSEC:.3f}\r")
        end = t0 + serial_s(3, 9600) + 0.004 + serial_s(body, 9600)
        clock.sleep(end - t0 - 1e-6)                # the other line's work: not yet in
        time.sleep(0.05)
        assert port.in_waiting == 0
        clock.sleep(2e-6)
        answer = port.read_until(b"\r")
        assert answer.startswith(b"4 003 ") and len(answer) == body
        assert float(answer.split()[2]) == pytest.approx(before, abs=6e-4)
        assert abs(plant.truth(noise=False)[0] / ARCSEC - before) > 0.05   # it moved meanwhile
        # the mark gone, the emulator moves the clock itself again (clause 15)
        clock.set_concurrent(emu.address, False)
        t1 = clock.now()
        port.write(b"d\r\n")
        answer = port.read_until(b"\r")
        assert clock.now() == t1 + serial_s(3, 9600) + 0.004 + serial_s(len(answer), 9600)


def test_concurrent_answers_queue_on_the_line(plant):
    """Two commands back to back on a concurrent port: the second answer leaves the line
    only after the first (one answer at a time on the instrument's line to the host)."""
    with ElcomatEmulator(plant, baudrate=9600).start() as emu, \
            serial.Serial(emu.address, timeout=0.2) as port:
        clock = plant.clock
        clock.set_concurrent(emu.address, True)
        t0 = clock.now()
        port.write(b"a\r\nd\r\n")
        clock.settle(emu.address)
        # the second command begins once the first's bytes are through: not handled yet
        assert emu.requests == 1 and clock.now() == t0
        got: list[tuple[float, bytes]] = []
        buf = bytearray()
        port.timeout = 0                            # a zero-timeout read polls the PTY

        def watch():
            buf.extend(port.read(4096))
            while b"\r" in buf:
                i = buf.index(b"\r")
                got.append((clock.now(), bytes(buf[:i + 1])))
                del buf[:i + 1]
        clock.add_watcher(watch)
        clock.sleep(0.2)
        a, d = got
        assert a[1].startswith(b"4 003 ") and d[1].startswith(b"8 ")
        assert a[0] == pytest.approx(t0 + serial_s(3 + len(a[1]), 9600), abs=1e-12)
        assert d[0] == pytest.approx(a[0] + serial_s(len(d[1]), 9600), abs=1e-12)
        assert emu.requests == 2


def test_a_concurrent_command_right_behind_another_measures_when_its_bytes_begin(plant):
    with ElcomatEmulator(plant, baudrate=9600).start() as emu, \
            serial.Serial(emu.address, timeout=0.2) as port:
        ring_ew(plant)
        clock = plant.clock
        clock.set_concurrent(emu.address, True)
        t0 = clock.now()
        first = plant.truth(noise=False)[0] / ARCSEC
        port.write(b"a\r\na\r\n")
        clock.settle(emu.address)
        seen = []
        clock.call_at(t0 + serial_s(3, 9600), lambda: seen.append(plant.truth(noise=False)[0] / ARCSEC))
        clock.sleep(0.2)
        port.timeout = 0
        got = port.read(4096).split(b"\r")
        assert [float(g.split()[2]) for g in got[:2]] == [pytest.approx(first, abs=6e-4),
                                                          pytest.approx(seen[0], abs=6e-4)]
        assert abs(seen[0] - first) > 0.01                  # the mirror moved in those 3 ms
