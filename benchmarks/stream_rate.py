"""The ELCOMAT's continuous output: records per second of rig time the driver receives from
the fake, at a baud rate, at the instrument's own rate (25 Hz, fakes/elcomat.py clause 11)
and with that rate lifted (what the wire alone carries: 8N1, ``timebase.wire.serial_s``).

    python benchmarks/stream_rate.py [--seconds 10] [--baud 9600,115200]

Rig time on a SimClock, so the figures are the same on any machine and every run; nothing
here is timed by the wall clock."""
from __future__ import annotations

import argparse
import sys

from drivers.autocollimator import ElcomatSensor
from fakes.elcomat import STREAM_HZ, ElcomatEmulator
from fakes.plant import Plant, PlantConfig
from timebase.clock import SimClock
from timebase.wire import serial_s

UNLIMITED_HZ = 1e4          # a device rate no line in question carries


def lines_per_second(baud: int, device_hz: float, seconds: float, step: float = 0.005) -> tuple[float, int]:
    """(records per second received, longest record's bytes) over ``seconds`` of streaming,
    read every ``step`` s as a sweep's sampling would."""
    plant = Plant(PlantConfig(), clock=SimClock(), seed=2)
    with ElcomatEmulator(plant, baudrate=baud, stream_hz=device_hz, range_arcsec=None).start() as emu, \
            ElcomatSensor.from_config({"port": emu.address, "baudrate": baud}, name="elcomat",
                                      clock=plant.clock) as sensor:
        sensor.start_stream()
        got = []
        for _ in range(round(seconds / step)):
            plant.clock.sleep(step)
            got += sensor.read_stream()
        sensor.stop_stream()
    longest = max(len(f"3 003 {r.x * 206264.806:.3f} {r.y * 206264.806:.3f}\r") for r in got)
    return len(got) / seconds, longest


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--baud", default="9600,115200")
    args = ap.parse_args(argv)
    try:
        bauds = [int(b) for b in args.baud.split(",")]
    except ValueError:
        print(f"stream_rate: --baud must be comma-separated integers, got {args.baud!r}", file=sys.stderr)
        return 2
    print(f"{'baud':>7} {'device rate/s':>13} {'lines/s':>8} {'record B':>8} {'wire bound/s':>12}")
    for baud in bauds:
        for hz in (STREAM_HZ, UNLIMITED_HZ):
            rate, longest = lines_per_second(baud, hz, args.seconds)
            label = f"{hz:.0f}" if hz != UNLIMITED_HZ else "unlimited"
            print(f"{baud:7d} {label:>13} {rate:8.1f} {longest:8d} {1 / serial_s(longest, baud):12.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
