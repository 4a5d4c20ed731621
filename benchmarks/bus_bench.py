"""Bus throughput, from one run: each driver against its fake, beside the protocol library's
raw client doing the same reads against the same fake, and the wire-time bound.

Sections live in ``benchmarks/bus_serial.py``, ``bus_modbus.py`` and ``bus_can.py``; each
exposes ``rows() -> list[dict]`` with keys ``bus``, ``what``, ``driver_tps``, ``raw_tps``,
``bound_tps`` (wire-time bound at the configured rate, transactions/s) and ``note``, plus
the spread keys of :func:`bus_measure.summary` (``ratio``, ``ratio_q1``/``ratio_q3``, ...).
This script imports the sections present and prints the machine, then one table (ratio =
driver / raw; vs bound = driver / wire-time bound) with each row's target on the paired
ratio and PASS/FAIL: a row may carry its own ``target`` (the serial rows: 0.95), otherwise
:data:`DEFAULT_TARGET`. Exit status 0 when every row passes, 1 otherwise.
Run: ``.venv/bin/python benchmarks/bus_bench.py [section ...]``.
"""
from __future__ import annotations

import importlib
import os
import platform
import sys
from pathlib import Path

SECTIONS = ("bus_serial", "bus_modbus", "bus_can")
DEFAULT_TARGET = 0.90   # paired driver/raw ratio a driver must reach (README: "at least 0.9")


def machine() -> str:
    """One line: the machine, the Python measured, and the load when the run started."""
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return (f"{platform.node() or 'host'}: {platform.machine()} {platform.processor() or ''}".rstrip()
            + f", {os.cpu_count()} CPUs, {platform.system()} {platform.release()}, Python "
            f"{platform.python_version()}; load average {load}")


def verdicts(rows: list[dict]) -> list[tuple[float, bool]]:
    """(target, passed) of each row: its paired ratio (its plain ratio if it has none)
    against its ``target`` or :data:`DEFAULT_TARGET`."""
    out = []
    for r in rows:
        target = r.get("target", DEFAULT_TARGET)
        got = r.get("paired", r.get("ratio"))
        if got is None and r.get("driver_tps") and r.get("raw_tps"):
            got = r["driver_tps"] / r["raw_tps"]
        out.append((target, got is not None and got >= target))
    return out


def collect(sections=SECTIONS) -> list[dict]:
    """Rows of every section module that exists (a missing one is skipped)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    out = []
    for name in sections:
        try:
            mod = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        out.extend(mod.rows())
    return out


def _fmt(x, spec):
    width = int(spec.split(".")[0] or 0)
    return "-".rjust(width) if x is None else format(x, spec)


def table(rows: list[dict]) -> str:
    """The rows as a fixed-width text table.

    driver/s and raw/s are medians over the interleaved slices, +-% half their interquartile
    range, ratio their quotient; paired is the median of the per-round driver/raw ratios with
    their quartiles [q1-q3] (rows without these: "-"). The rows also carry ``best_ratio``
    (best slice / best slice), not shown: on a shared machine it follows lucky slices."""
    head = (f"{'bus':<10} {'what':<44} {'driver/s':>8} {'+-%':>3} {'raw/s':>7} {'+-%':>3} "
            f"{'ratio':>5} {'paired [q1-q3]':<16} {'target':>9} {'bound/s':>7} {'vs bnd':>6}  note")
    lines = [head, "-" * len(head)]
    for r, (target, ok) in zip(rows, verdicts(rows)):
        d, raw, b = r.get("driver_tps"), r.get("raw_tps"), r.get("bound_tps")
        ratio = d / raw if d and raw else None
        paired = (f"{r['paired']:.2f} [{r['paired_q1']:.2f}-{r['paired_q3']:.2f}]"
                  if "paired" in r else "-")
        vs = d / b if d and b else None
        di, ri = r.get("driver_iqr"), r.get("raw_iqr")
        lines.append(f"{r['bus']:<10} {r['what']:<44} {_fmt(d, '8.0f')} "
                     f"{_fmt(None if di is None else 50 * di, '3.0f')} {_fmt(raw, '7.0f')} "
                     f"{_fmt(None if ri is None else 50 * ri, '3.0f')} {_fmt(ratio, '5.2f')} "
                     f"{paired:<16} {f'>={target:.2f} ' + ('PASS' if ok else 'FAIL'):>9} {_fmt(b, '7.0f')} "
                     f"{_fmt(vs, '6.2f')}  {r.get('note', '')}")
    rounds = sorted({r["rounds"] for r in rows if "rounds" in r})
    if rounds:
        lines.append(f"(driver and raw interleaved, ABBA order, in {'/'.join(map(str, rounds))} "
                     f"rounds of short slices per row; on a loaded machine judge by 'paired': "
                     f"each round's two sides saw the same load)")
    return "\n".join(lines)


def main(argv=None) -> int:
    print(f"machine: {machine()}")
    rows = collect((argv if argv is not None else sys.argv[1:]) or SECTIONS)
    print(table(rows))
    return 0 if all(ok for _, ok in verdicts(rows)) else 1


if __name__ == "__main__":
    sys.exit(main())
