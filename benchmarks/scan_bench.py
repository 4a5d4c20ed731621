"""Scan benchmark: the run engine's own overhead per frame and the run log's throughput, from
one run on the simulated rig.

Controller overhead = wall time of the run minus the time spent inside driver calls (the
wire, the emulators answering) minus the time spent waiting on the rig's clock; what is left
is the engine's own work per frame: polling logic, settle rule, comparison through the
model, building and committing the frame. Beside it: the engine thread's CPU time outside
and inside driver calls, the driver calls the engine makes per frame, and the bus
transactions per frame, counted on each link where its requests are written (a request and
its replies is one transaction; retries count).

Logging throughput is measured on the path the engine uses: :meth:`RunLog.log_frame`, one
transaction per frame holding the frame and its settle samples, on the run's own frames and
samples, replicated. The batched figure (``executemany`` of many frames in one transaction,
which the engine does not use) is printed beside it, labelled as such, without a target.

    .venv/bin/python benchmarks/scan_bench.py [--scene scenes/full_disk.toml] [--rig FILE]
                                             [--runs 5] [--log-frames 20000] [--quick]

Targets: overhead < 1 ms per frame; per-frame-commit logging >= 20 000 frames/s. Prints
PASS/FAIL beside each, and the machine. Exit status 0 when both targets are met, 1 otherwise.
"""
from __future__ import annotations

import argparse
import os
import platform
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.engine import EngineOptions, run_scene  # noqa: E402
from bench.runlog import FRAME_COLUMNS, RunLog  # noqa: E402

OVERHEAD_TARGET_S = 1e-3
LOG_TARGET_FPS = 20_000      # one transaction per frame, the engine's path


def machine() -> str:
    """One line describing the machine and the software measured."""
    return (f"{platform.node() or 'host'}: {platform.machine()} {platform.processor() or ''}".rstrip()
            + f", {os.cpu_count()} CPUs, {platform.system()} {platform.release()}, Python "
            f"{platform.python_version()}, SQLite {sqlite3.sqlite_version}")


def measure_run(scene: str, rig: str | None, out: Path):
    """Run the scene once; returns the RunResult (with its Timing, CPU time included)."""
    return run_scene(scene, rig_path=rig, out_dir=out,
                     options=EngineOptions(handle_signals=False, cpu_timing=True))


def _replicas(frames: list[dict], samples: dict, n: int):
    """``n`` (frame, samples) pairs cycling through the run's frames: repeat 0, idx 0..n-1."""
    out = []
    for k in range(n):
        f = frames[k % len(frames)]
        rec = dict(f)
        rec.pop("run_id", None)
        rec["repeat"], rec["idx"] = 0, k
        out.append((rec, samples.get((f["repeat"], f["idx"]), [])))
    return out


def measure_logging(out: Path, frames: list[dict], samples: dict, n: int,
                    batch: int) -> dict:
    """Logging rates writing ``n`` replicas of the run's ``frames`` (and their ``samples``,
    ``{(repeat, idx): [(t, counts_ns, counts_ew), ...]}``) into a fresh log.

    Keys: ``per_frame`` (frames/s through ``log_frame``, one transaction each, samples
    included: the engine's path), ``per_frame_cpu_s`` (this thread's CPU per frame there),
    ``samples_per_frame``, ``batched`` (frames/s through ``log_rows`` in transactions of
    ``batch`` frames, without samples)."""
    recs = _replicas(frames, samples, n)
    with RunLog(out / "throughput.sqlite") as log:
        rid = log.start_run(scene_path="bench", scene_text="bench", rig_text="bench")
        t, c = time.perf_counter(), time.thread_time()
        for rec, smp in recs:
            log.log_frame(rid, rec, smp)
        wall, cpu = time.perf_counter() - t, time.thread_time() - c
        assert log.frame_count(rid) == n
        rid2 = log.start_run(scene_path="bench", scene_text="bench", rig_text="bench")
        rows = [tuple(rec.get(col) for col in FRAME_COLUMNS) for rec, _ in recs]
        t = time.perf_counter()
        for i in range(0, n, batch):
            log.log_rows(rid2, rows[i:i + batch])
        batched = n / (time.perf_counter() - t)
        assert log.frame_count(rid2) == n
        assert log.integrity_check() == "ok"
    return {"per_frame": n / wall, "per_frame_cpu_s": cpu / n, "batched": batched,
            "samples_per_frame": sum(len(s) for _, s in recs) / n}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "full_disk.toml"))
    ap.add_argument("--rig", default=None, help="rig file (default: the simulated rig)")
    ap.add_argument("--runs", type=int, default=5, help="runs of the scene (median reported)")
    ap.add_argument("--log-frames", type=int, default=20_000)
    ap.add_argument("--batch", type=int, default=10_000, help="frames per transaction (batched figure)")
    ap.add_argument("--quick", action="store_true", help="small logging sample (smoke test)")
    args = ap.parse_args(argv)
    n = 5_000 if args.quick else args.log_frames

    print(f"machine: {machine()}")
    runs = 1 if args.quick else max(1, args.runs)
    with tempfile.TemporaryDirectory() as d:
        out = Path(d)
        results = [measure_run(args.scene, args.rig, out) for _ in range(runs)]
        with RunLog(out / "runlog.sqlite") as log:  # any run's frames: they are replicated
            rid0 = results[0].run_id
            frames = log.frames(rid0)
            samples: dict = {}
            for rep, idx, t, a, b in log.samples(rid0):
                samples.setdefault((rep, idx), []).append((t, a, b))
        lg = measure_logging(out, frames, samples, n, args.batch)

    # the median run (by overhead) stands for the set: the machine is shared, and one
    # run can be slowed by whatever else is running
    results.sort(key=lambda r: r.timing.overhead_s / max(r.timing.frames, 1))
    res = results[len(results) // 2]
    t = res.timing
    f = max(t.frames, 1)
    per = t.overhead_s / f
    ok_over = per < OVERHEAD_TARGET_S
    ok_log = lg["per_frame"] >= LOG_TARGET_FPS
    print(f"run {res.run_id} of {Path(args.scene).name}: {t.frames} frames, {res.status}, "
          f"scan {res.summary.get('scan_time_s') or 0:.2f} s on the rig clock"
          + (f" (median of {runs} runs by overhead)" if runs > 1 else ""))
    print(f"  wall {t.wall_s * 1e3 / f:8.3f} ms/frame   in driver calls {t.device_s * 1e3 / f:8.3f} ms/frame"
          f"   waiting on the clock {t.wait_s * 1e3 / f:8.3f} ms/frame")
    print(f"  of which logging (per-frame commit) {t.log_s * 1e3 / f:.3f} ms/frame")
    if runs > 1:
        each = ", ".join(f"{r.timing.overhead_s * 1e3 / max(r.timing.frames, 1):.3f}" for r in results)
        print(f"  overhead of each run (ms/frame, sorted): {each}")
    print(f"controller overhead: {per * 1e3:.3f} ms/frame (target < {OVERHEAD_TARGET_S * 1e3:g} ms)"
          f"  {'PASS' if ok_over else 'FAIL'}")
    print(f"  engine thread CPU: outside driver calls {t.overhead_cpu_s * 1e3 / f:.3f} ms/frame, "
          f"inside driver calls {t.device_cpu_s * 1e3 / f:.3f} ms/frame (the wall figure also "
          f"holds GIL and CPU contention from the emulators' threads and other processes)")
    bus = t.bus_transactions
    links = ", ".join(f"{name} {'not counted' if k is None else f'{k / f:.2f}'}"
                      for name, k in sorted(t.link_requests.items()))
    print(f"  per frame: {t.device_calls / f:.2f} driver calls, "
          f"{'-' if bus is None else f'{bus / f:.2f}'} bus transactions (requests sent, by link: {links})")
    print(f"logging, one transaction per frame (the engine's path: log_frame, frame + "
          f"{lg['samples_per_frame']:.1f} settle samples, WAL, synchronous=NORMAL, {n} frames): "
          f"{lg['per_frame']:,.0f} frames/s (target >= {LOG_TARGET_FPS:,})  {'PASS' if ok_log else 'FAIL'}")
    print(f"  (this thread's CPU {lg['per_frame_cpu_s'] * 1e6:.1f} us/frame, i.e. "
          f"{1 / lg['per_frame_cpu_s']:,.0f} frames per CPU second)")
    print(f"logging, batched (not the engine's path: {args.batch} frames per transaction, no samples, "
          f"{n} frames): {lg['batched']:,.0f} frames/s")
    return 0 if ok_over and ok_log else 1


if __name__ == "__main__":
    sys.exit(main())
