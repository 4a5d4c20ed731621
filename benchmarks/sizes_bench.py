"""Sizes benchmark: how fast an oversized scene is refused, and memory per planned frame.

1. Time to refuse a +-89 deg box (0.7 deg frames, ~94 000 first-pass candidates) on the
   default rig, whose soft limits it exceeds: refused from the region's bounds before any
   frame is built (``bench.scene.planner._refuse_from_bounds``). Target: well under a second
   (was 34 s and 0.9 GB here, 86 s and 1 GB on a slower machine). Wall time of
   ``make_plan`` in-process, best of ``--runs``, and of a ``bench plan`` subprocess (imports
   included).
2. Planning memory per frame: tracemalloc's peak over ``make_plan`` divided by the plan's
   frames, for boxes of 0.2 and 0.1 deg frames (13 456 and 53 824 frames). Target: < 1 KB
   (was ~4.5 KB). tracemalloc sees Python allocations only: the footprint polygons'
   coordinates live in GEOS (C++), 64 vertices x 16 B ~ 1 KB a frame more, outside the figure
   (``ru_maxrss`` is printed beside it for that reason).
3. End-of-run summary memory per frame: tracemalloc's peak while reading a run's logged
   frames for the summary, every row as a dict (as before) against ``FrameColumns`` (the
   summary's columns, one at a time, as the engine now does), on a simulated run.

    .venv/bin/python benchmarks/sizes_bench.py [--runs 3] [--quick]

Exit status 0 when the refusal and the planning targets are met, 1 otherwise.
"""
from __future__ import annotations

import argparse
import dataclasses
import gc
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.scene.config import load_rig, load_scene  # noqa: E402
from bench.errors import InputError  # noqa: E402
from bench.scene.planner import make_plan  # noqa: E402

BOX = """name = "{name}"
[mirror]
mode = "planar"
[region]
kind = "box"
ew_min_deg = {lo}
ew_max_deg = {hi}
ns_min_deg = {lo}
ns_max_deg = {hi}
[frame]
ew_deg = {frame}
ns_deg = {frame}
overlap = 0.1
"""


def _scene(folder: Path, name: str, lo: float, hi: float, frame: float) -> Path:
    p = folder / f"{name}.toml"
    p.write_text(BOX.format(name=name, lo=lo, hi=hi, frame=frame), encoding="utf-8")
    return p


def refusal(folder: Path, rig, runs: int) -> bool:
    path = _scene(folder, "huge", -89.0, 89.0, 0.7)
    scene = load_scene(path)
    best = float("inf")
    for _ in range(runs):
        t0 = time.perf_counter()
        try:
            make_plan(scene, rig)
            raise SystemExit("the +-89 deg box was planned: the benchmark's premise is wrong")
        except InputError as exc:
            msg = str(exc)
        best = min(best, time.perf_counter() - t0)
    t0 = time.perf_counter()
    cmd = subprocess.run([sys.executable, "-m", "bench.cli", "plan", str(path)], cwd=ROOT,
                         capture_output=True, text=True)
    whole = time.perf_counter() - t0
    ok = best < 0.5 and cmd.returncode == 2
    print(f"refuse +-89 deg box (0.7 deg frames): make_plan {best * 1e3:.1f} ms (best of {runs}), "
          f"`bench plan` {whole:.2f} s exit {cmd.returncode}  target < 500 ms  "
          f"{'PASS' if ok else 'FAIL'}")
    print(f"  {msg[:160]}...")
    return ok


def planning_memory(folder: Path, rig, quick: bool) -> bool:
    ok = True
    make_plan(load_scene(_scene(folder, "warm", -1.0, 1.0, 1.0)), rig)  # imports, caches
    for frame in (0.2,) if quick else (0.2, 0.1):
        scene = load_scene(_scene(folder, f"box{frame}", -10.0, 10.0, frame))
        gc.collect()
        tracemalloc.start()
        t0 = time.perf_counter()
        plan = make_plan(scene, rig)
        wall = time.perf_counter() - t0
        cur, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        n = len(plan.frames)
        per = peak / n
        ok &= per < 1024
        print(f"plan box +-10 deg, {frame} deg frames: {n} frames in {wall:.1f} s; traced peak "
              f"{per:.0f} B/frame, kept {cur / n:.0f} B/frame  target < 1024  "
              f"{'PASS' if per < 1024 else 'FAIL'}")
        del plan
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    print(f"  process max RSS so far {rss / 1024:.0f} MB (GEOS polygons are outside tracemalloc)")
    return ok


def summary_memory(folder: Path, rig, quick: bool) -> None:
    from bench.store import runlog
    from bench.analysis.compare import FrameColumns, summarize
    from bench.run.session import run_scene

    path = ROOT / "scenes" / "full_disk.toml"
    scene = dataclasses.replace(load_scene(path), repeats=2 if quick else 10)
    out = folder / "run"
    res = run_scene(path, scene=scene, rig_cfg=rig, out_dir=out)
    with runlog.RunLog(out / "runlog.sqlite") as log:
        for label, read in (("every row as a dict", lambda: log.frames(res.run_id)),
                            ("FrameColumns (the engine's)",
                             lambda: FrameColumns.from_log(log, res.run_id))):
            gc.collect()
            tracemalloc.start()
            frames = read()
            summarize(frames, ground=True)
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            print(f"summary of {len(frames)} logged frames, {label}: traced peak "
                  f"{peak / len(frames):.0f} B/frame")
            del frames


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="one planning size, a short run")
    args = ap.parse_args(argv)
    print(f"machine: {platform.machine()} {platform.processor() or ''} {os.cpu_count()} cpus, "
          f"Python {platform.python_version()}")
    rig = load_rig(None)
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        ok = refusal(folder, rig, args.runs)
        ok &= planning_memory(folder, rig, args.quick)
        summary_memory(folder, rig, args.quick)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
