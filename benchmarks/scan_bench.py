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
samples, replicated, five times into a fresh log each (the median round is reported, with
the range: on a shared VM one pass differs from the next by up to a third). The batched
figure (``executemany`` of many frames in one transaction, which the engine does not use) is
printed beside it, labelled as such, without a target.

    .venv/bin/python benchmarks/scan_bench.py [--scene scenes/full_disk.toml] [--rig FILE]
                                             [--runs 5] [--log-frames 20000] [--quick]
                                             [--instant] [--compare-calls 5000]
    .venv/bin/python benchmarks/scan_bench.py --rigs rigs/sim.toml rigs/sim-serial.toml ...

``--rigs`` prints, per rig, the bus transactions per frame (every link, the truth sensor
included, over the logged frames; target at most 8), the bus share of the scan (the plan's
estimate: bench.scene.buscost) and the scan time against the plant's own limit: each frame's
move as the plant's trapezoid (fakes.plant.profile) from the rig's profiles, plus the dwell,
plus the wire time (timebase.wire) of the transactions a frame cannot skip — each axis's
move command, one status read, one encoder read and one truth reading on its own line beside
it (the later of the two) — sized here, not taken
from the engine's timing (target: within 10 %; judged only on a rig whose clock charges the
wire time, since a scan that pays none would beat any limit that counts it).

``--instant`` also runs the engine on in-process devices (drivers.base interfaces, on a
simulated clock) that answer at once: what is left is the engine thread's own time per frame,
log commit included, with nothing of the emulators, their threads or the wire. Reported as
the median of ``--runs`` runs, with the comparison on the model's scalar path (what the
engine runs) and, beside it, on the array path (``compare_frame_array``), against the
issue's target of 0.2 ms/frame. A microbenchmark of ``compare_frame`` per call, scalar and
array path side by side on the scene's own frames, is printed in every run.

``--viewers N`` runs the scene ``--runs`` times with no live view and as many times with the
live view (``bench scan --serve``'s server, in this process) and N viewers in separate processes
reading its event stream (one reads as fast as it can, one slowly, one not at all: a stalled
browser), alternately, and prints the engine thread's CPU per frame of both (medians) against
the issue's target: within 10 % with three viewers attached.

Targets: overhead < 1 ms per frame; per-frame-commit logging >= 20 000 frames/s. Prints
PASS/FAIL beside each, and the machine. Exit status 0 when both targets are met, 1 otherwise.
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import sqlite3
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.run.engine import EngineOptions

from bench.run.session import run_scene  # noqa: E402
from bench.store.runlog import FRAME_COLUMNS, RunLog  # noqa: E402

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


LOG_ROUNDS = 5      # per-frame logging rounds, each into a fresh log (median reported)


def measure_logging(out: Path, frames: list[dict], samples: dict, n: int,
                    batch: int, rounds: int = LOG_ROUNDS) -> dict:
    """Logging rates writing ``n`` replicas of the run's ``frames`` (and their ``samples``,
    ``{(repeat, idx): [(t, counts_ns, counts_ew), ...]}``) into a fresh log, ``rounds``
    times (a shared VM's rate moves by a third from one pass to the next: the median stands
    for the set, the range beside it).

    Keys: ``per_frame`` (the median round's frames/s through ``log_frame``, one transaction
    each, samples included: the engine's path), ``per_frame_range`` (the slowest and fastest
    rounds), ``per_frame_cpu_s`` (this thread's CPU per frame in the median round),
    ``samples_per_frame``, ``batched`` (frames/s through ``log_rows`` in transactions of
    ``batch`` frames, without samples, once)."""
    recs = _replicas(frames, samples, n)
    per: list[tuple[float, float]] = []
    for k in range(max(1, rounds)):
        with RunLog(out / f"throughput{k}.sqlite") as log:
            rid = log.start_run(scene_path="bench", scene_text="bench", rig_text="bench")
            t, c = time.perf_counter(), time.thread_time()
            for rec, smp in recs:
                log.log_frame(rid, rec, smp)
            wall, cpu = time.perf_counter() - t, time.thread_time() - c
            assert log.frame_count(rid) == n
            if k == 0:
                rid2 = log.start_run(scene_path="bench", scene_text="bench", rig_text="bench")
                rows = [tuple(rec.get(col) for col in FRAME_COLUMNS) for rec, _ in recs]
                t = time.perf_counter()
                for i in range(0, n, batch):
                    log.log_rows(rid2, rows[i:i + batch])
                batched = n / (time.perf_counter() - t)
                assert log.frame_count(rid2) == n
            assert log.integrity_check() == "ok"
        per.append((n / wall, cpu / n))
    per.sort()
    mid = per[len(per) // 2]
    return {"per_frame": mid[0], "per_frame_range": (per[0][0], per[-1][0]),
            "per_frame_cpu_s": mid[1], "batched": batched, "rounds": len(per),
            "samples_per_frame": sum(len(s) for _, s in recs) / n}


INSTANT_TARGET_S = 0.2e-3    # the engine's own cost per frame on instant devices (the issue's)


# -- instant devices: drivers.base interfaces answering at once, in process ---------------------

class _InstantAxis:
    """An Axis that is where it was sent the moment it is asked (drivers.base.Axis)."""

    def __init__(self, name, clock):
        self.name, self.clock = name, clock
        self.pos, self.enabled, self.homed = 0, False, False

    def enable(self):
        self.enabled = True

    def disable(self):
        self.enabled = False

    def home(self):
        self.pos, self.homed = 0, True

    def move_to(self, steps):
        self.pos = int(steps)

    def stop(self):
        pass

    def status(self):
        from drivers.base import make_status
        return make_status(self.pos, False, self.enabled, self.homed, None, self.clock.now())

    def position(self):
        return self.pos

    def close(self):
        pass


class _InstantEncoder:
    """An Encoder reading its axis's angle exactly, in counts (drivers.base.Encoder)."""

    def __init__(self, name, axis, axis_cfg, enc_cfg, clock):
        self.name, self.axis, self.clock = name, axis, clock
        self.k = 1.0 / axis_cfg.steps_per_rad
        self.home, self.cpr, self.zero = axis_cfg.home, enc_cfg.counts_per_rad, enc_cfg.zero_counts

    def read(self):
        from drivers.base import EncoderReading
        return EncoderReading(round((self.axis.pos * self.k + self.home) * self.cpr) + self.zero,
                              self.clock.now())

    def close(self):
        pass


class _InstantTruth:
    """A TruthSensor seeing the optical angles of the axes' pose through the scene's mirror."""

    name = "truth"

    def __init__(self, axes, cfgs, mirror, clock):
        self.axes, self.cfgs, self.mirror, self.clock = axes, cfgs, mirror, clock

    def read(self):
        import math

        from bench.model import scalar
        from drivers.base import make_truth
        b, a = (ax.pos / c.steps_per_rad + c.home for ax, c in zip(self.axes, self.cfgs))
        sx, sy, sz = scalar.forward_los(self.mirror, b, a)
        return make_truth(math.atan2(sx, -sy), math.atan2(sz, -sy), self.clock.now())

    def close(self):
        pass


class _InstantRig:
    def __init__(self, cfg, mirror):
        from timebase.clock import SimClock

        self.config, self.clock, self.sim = cfg, SimClock(), None
        self.axes = {r: _InstantAxis(f"axis.{r}", self.clock) for r in ("ns", "ew")}
        self.encoders = {r: _InstantEncoder(f"encoder.{r}", self.axes[r], cfg.axes[r], cfg.encoders[r],
                                            self.clock) for r in ("ns", "ew")}
        self.truth = (None if cfg.truth is None else
                      _InstantTruth([self.axes["ns"], self.axes["ew"]], [cfg.axes["ns"], cfg.axes["ew"]],
                                    mirror, self.clock))


def measure_instant(scene_path: str, rig: str | None, out: Path, runs: int, array_path: bool = False):
    """Engine runs of the scene on instant devices: (Timing of each run, the first run's
    frames without their wall times, its events as (kind, message)).
    ``array_path``: the comparison on compare_frame_array (the model's numpy path) instead."""
    import bench.run.motion as engine  # where the engine calls compare_frame
    from bench.analysis.compare import compare_frame, compare_frame_array
    from bench.scene.config import load_rig, load_scene
    from bench.run.engine import Engine
    from bench.scene.planner import make_plan

    scene = load_scene(scene_path)
    cfg = load_rig(rig)
    plan = make_plan(scene, cfg)
    text = Path(scene_path).read_text(encoding="utf-8")
    timings = []
    engine.compare_frame = compare_frame_array if array_path else compare_frame
    try:
        for k in range(runs):
            d = out / f"instant-{'array' if array_path else 'scalar'}-{k}"
            d.mkdir()
            with RunLog(d / "runlog.sqlite") as log:
                eng = Engine(scene, plan, _InstantRig(cfg, scene.mirror), log, scene_text=text,
                             rig_text="instant devices",
                             options=EngineOptions(handle_signals=False, control_dir=d))
                # the engine thread's CPU from the first frame's start to the last frame's
                # commit (run finish): two thread_time calls per run, as each costs ~2 us here
                marks: dict = {}
                measure, finish = eng._measure, log.finish

                def first_measure(fr, _m=measure, _marks=marks):
                    _marks.setdefault("c0", time.thread_time())
                    return _m(fr)

                def on_finish(*a, _f=finish, _marks=marks, **kw):
                    _marks.setdefault("c1", time.thread_time())
                    return _f(*a, **kw)

                eng._measure, log.finish = first_measure, on_finish
                res = eng.run()
                del log.finish
                res.timing.cpu_s = marks["c1"] - marks["c0"]
                assert res.status == "completed", (res.status, res.reason)
                timings.append(res.timing)
                if k == 0:  # what the run logged, for the two paths to be compared
                    frames = [{c_: v for c_, v in f.items() if c_ not in ("wall_time", "run_id")}
                              for f in log.frames(res.run_id)]
                    events = [(e["kind"], e["message"]) for e in log.events(res.run_id)]
    finally:
        engine.compare_frame = compare_frame
    return timings, frames, events


def measure_compare(scene_path: str, rig: str | None, calls: int) -> dict:
    """compare_frame per call (s), scalar path and array path, on the scene's own frames (the
    poses the planner commands, truth and ground errors as the scene has them)."""
    from bench.analysis.compare import compare_frame, compare_frame_array
    from bench.scene.config import load_rig, load_scene
    from bench.scene.planner import make_plan

    scene = load_scene(scene_path)
    cfg = load_rig(rig)
    plan = make_plan(scene, cfg)
    m = scene.mirror
    kws = []
    for fr in plan.frames:
        b = float(cfg.axes["ns"].to_angle(int(fr.steps_ns)))
        a = float(cfg.axes["ew"].to_angle(int(fr.steps_ew)))
        kws.append(dict(target_ew=float(fr.ew), target_ns=float(fr.ns), cmd_beta=b, cmd_alpha=a,
                        enc_beta=b + 2e-6, enc_alpha=a - 3e-6,
                        truth=(float(fr.ew) + 1e-6, float(fr.ns) - 1e-6) if cfg.truth is not None else None,
                        sub_lon=scene.sub_lon, mounting=cfg.mounting))
    same = sum(compare_frame(m, **kw) == compare_frame_array(m, **kw) for kw in kws)
    out = {"frames": len(kws), "identical": same}
    for name, fn in (("scalar", compare_frame), ("array", compare_frame_array)):
        reps = []
        for _ in range(5):
            t = time.perf_counter()
            for i in range(calls):
                fn(m, **kws[i % len(kws)])
            reps.append((time.perf_counter() - t) / calls)
        out[name] = sorted(reps)[2]
    return out


VIEWER = r"""
import http.client, sys, time, urllib.parse
u = urllib.parse.urlsplit(sys.argv[1])
mode = sys.argv[2]
c = http.client.HTTPConnection(u.hostname, u.port, timeout=120)
c.request("GET", u.path)
r = c.getresponse()
if mode == "stalled":
    time.sleep(120)
while True:
    b = r.read1(65536 if mode == "reading" else 256)
    if not b:
        break
    if mode == "slow":
        time.sleep(0.05)
"""
VIEWER_MODES = ("reading", "slow", "stalled")
VIEWERS_TARGET = 0.10  # engine-thread CPU per frame within 10 % of none


def measure_viewers(scene: str, rig: str | None, out: Path, runs: int, n: int) -> dict:
    """Engine-thread CPU per frame without the live view and with it and ``n`` viewers in
    separate processes (alternating runs); per-frame figures, both CPU and outside driver calls."""
    import subprocess

    from bench.live.server import LiveServer
    from bench.live.sources import ScanSource
    from bench.run.control import Control

    got: dict = {"none": [], "viewers": [], "dropped_display": 0, "dropped_viewers": 0}
    for k in range(runs):
        for label in ("none", "viewers"):
            d = out / f"{label}-{k}"
            opts = EngineOptions(handle_signals=False, cpu_timing=True)
            if label == "none":
                res = run_scene(scene, rig_path=rig, out_dir=d, options=opts)
            else:
                control = Control(d)
                source = ScanSource(control, d)
                server = LiveServer(source).start()
                procs = [subprocess.Popen([sys.executable, "-c", VIEWER,
                                           server.url + "api/run/0/stream",
                                           VIEWER_MODES[i % len(VIEWER_MODES)]])
                         for i in range(n)]
                try:
                    end = time.monotonic() + 20
                    while len(source.the_channel.viewers) < n and time.monotonic() < end:
                        time.sleep(0.02)
                    if len(source.the_channel.viewers) < n:
                        raise RuntimeError(f"only {len(source.the_channel.viewers)} of {n} viewers connected")
                    res = run_scene(scene, rig_path=rig, out_dir=d, options=opts,
                                    displays=[source.display], control=control)
                    source.display.close()
                    got["dropped_display"] += source.display.dropped
                    got["dropped_viewers"] += sum(v.dropped for v in list(source.the_channel.viewers))
                finally:
                    source.close()
                    server.stop()
                    for p in procs:
                        p.kill()
                        p.wait(10)
            t = res.timing
            f = max(t.frames, 1)
            got[label].append((t.cpu_s / f, t.overhead_cpu_s / f))
    return got


def _median(xs):
    return sorted(xs)[len(xs) // 2]


# -- per rig: transactions per frame, the bus share, the ratio to the plant's own limit --------

TXN_TARGET = 8.0             # transactions per frame, every link (truth sensor included)
LIMIT_TARGET = 1.10          # scan time within 10 % of the limit (the issue: on sim-serial)


def _wire_limit_per_frame(rig, targets, ew: float, ns: float) -> float:
    """Wire time (s) of the transactions one frame cannot skip, from the rig's devices and
    timebase.wire alone (sized here, not taken from the engine or bench.scene.buscost): each
    axis's move command, one status read confirming arrival, one read of the encoders and one
    truth reading, side by side on their own lines (the later of the two)."""
    import struct

    from timebase import wire

    def p(dev, key, default):
        return dev.params.get(key, default)

    axes = [rig.axes[r] for r in ("ns", "ew")]
    encs = [rig.encoders[r] for r in ("ns", "ew")]
    tcp = rig.bus == "tcp"
    total = 0.0

    def rtu(dev, out, back):
        if tcp:
            return wire.TCP_LATENCY_S
        b = p(dev, "baudrate", 115200)
        return wire.rtu_frame_s(out, b) + wire.rtu_frame_s(back, b)

    kinds = {a.driver for a in axes}
    if kinds == {"zaber-ascii"}:
        b = p(axes[0], "baudrate", 115200)
        for a, t in zip(axes, targets):      # "/1 1 42 move abs N:CC\n", "@01 1 42 OK BUSY -- 0:CC\r\n"
            total += wire.serial_s(len(f"/1 1 42 move abs {t}:CC\n") + 26, b)
        total += wire.serial_s(len("/0 1 42 get pos:CC\n")
                               + sum(len(f"@01 1 42 OK IDLE -- {t}:CC\r\n") for t in targets), b)
    elif kinds == {"modbus-drive"}:
        for a in axes:                       # FC16 of 8 words (25 bytes, 8 back); mapped FC03 of 3
            total += rtu(a, 25, 8) + rtu(a, 8, 11)
    elif kinds == {"cia402"}:
        rate = p(axes[0], "bitrate", 1_000_000)
        for a, t in zip(axes, targets):      # bit 4 low, then its edge: two RPDO1 frames
            total += 2 * wire.can_frame_s(0x200 + p(a, "node_id", 1), struct.pack("<iH", t, 0x3F), rate)
    enc = 0.0
    if {e.driver for e in encs} == {"cia406"} or kinds == {"cia402"}:
        rate = 1_000_000
        sync = wire.can_frame_s(0x80, b"", rate) + sum(
            wire.can_frame_s(0x181 + i, bytes(6 if i < 2 else 4), rate) for i in range(4))
        if kinds == {"cia402"}:
            total += sync                    # the arrival SYNC
        enc = sync                           # the encoders'
    else:
        for e in encs:                       # FC03 of 2 registers per unit
            enc += rtu(e, 8, 9)
    truth = 0.0
    if rig.truth is not None and rig.truth.driver == "elcomat":
        arcsec = math.pi / 648000
        answer = len(f"4 003 {ew / arcsec:.3f} {ns / arcsec:.3f}\r")
        truth = wire.serial_s(3 + answer, p(rig.truth, "baudrate", 9600))
    # the ELCOMAT is on its own serial line: its reading can be on the wire while the
    # encoders are read on theirs, so a frame cannot skip the later of the two
    return total + max(enc, truth)


def scan_limit(scene_path: str, rig_path: str) -> dict:
    """The plant's own limit for the scene on the rig (s): motion (each frame's move as the
    plant's trapezoid, fakes.plant.profile, from the rig's axis profiles), plus settle (the
    dwell), plus the wire time of what a frame cannot skip (:func:`_wire_limit_per_frame`)."""
    from bench.scene.config import load_rig, load_scene
    from bench.scene.planner import make_plan
    from fakes.plant.profile import trapezoid

    scene, rig = load_scene(scene_path), load_rig(rig_path)
    plan = make_plan(scene, rig)
    prev = [0, 0]
    motion = settle = wire_s = 0.0
    for fr in plan.frames:
        tgt = [int(fr.steps_ns), int(fr.steps_ew)]
        motion += max(sum(d for d, _ in trapezoid(float(x0), 0.0, float(x1), rig.axes[r].max_speed,
                                                   rig.axes[r].accel))
                      for r, x0, x1 in zip(("ns", "ew"), prev, tgt))
        settle += scene.settle.dwell_s
        wire_s += _wire_limit_per_frame(rig, tgt, float(fr.ew), float(fr.ns))
        prev = tgt
    return {"motion": motion, "settle": settle, "wire": wire_s, "total": motion + settle + wire_s,
            "plan": plan, "rig": rig}


def _charges_wire(rig_cfg) -> bool:
    """Does the simulated rig's clock move during a transaction (the fakes charging wire time)?"""
    from bench.run.rig import open_rig

    with open_rig(rig_cfg) as r:
        t0 = r.clock.now()
        r.encoders["ns"].read()
        return r.clock.now() > t0


def measure_rigs(scene: str, rigs: list[str], out: Path) -> list[dict]:
    """Per rig: one run of the scene; transactions per frame (every link), the bus share of
    the plan's estimate, the scan time against :func:`scan_limit`."""
    rows = []
    for i, rig in enumerate(rigs):
        lim = scan_limit(scene, rig)
        res = run_scene(scene, rig_path=rig, out_dir=out / f"rig-{i}",
                        options=EngineOptions(handle_signals=False))
        t = res.timing
        frames = max(res.frames_logged if hasattr(res, "frames_logged") else t.frames, 1)
        plan = lim["plan"]
        rows.append({"rig": Path(rig).stem, "status": res.status, "frames": frames,
                     "txn": None if t.bus_transactions is None else t.bus_transactions / frames,
                     "links": {k: (None if v is None else v / frames) for k, v in t.link_requests.items()},
                     "bus_share": plan.bus_s / plan.estimated_duration_s,
                     "scan": res.summary.get("scan_time_s") or 0.0, "limit": lim,
                     "charged": _charges_wire(lim["rig"])})
    return rows


def print_rigs(rows: list[dict]) -> bool:
    ok = True
    for r in rows:
        lim = r["limit"]
        ratio = r["scan"] / lim["total"]
        txn_ok = r["txn"] is not None and r["txn"] <= TXN_TARGET
        ok = ok and txn_ok
        links = ", ".join(f"{k} {v:.2f}" for k, v in sorted(r["links"].items()) if v is not None)
        print(f"rig {r['rig']}: {r['frames']} frames, {r['status']}; {r['txn']:.2f} transactions per frame "
              f"(target <= {TXN_TARGET:g})  {'PASS' if txn_ok else 'FAIL'}  ({links})")
        judged = "PASS" if ratio <= LIMIT_TARGET else "FAIL"
        if not r["charged"]:
            judged = "not judged: this rig's clock does not charge wire time yet"
        print(f"  bus share of the scan (the plan's estimate): {100 * r['bus_share']:.1f} %; scan "
              f"{r['scan']:.3f} s against the plant's limit {lim['total']:.3f} s (motion "
              f"{lim['motion']:.3f} + settle {lim['settle']:.3f} + unskippable wire {lim['wire']:.3f}): "
              f"ratio {ratio:.3f} (target <= {LIMIT_TARGET:.2f})  {judged}")
    return ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default=str(ROOT / "scenes" / "full_disk.toml"))
    ap.add_argument("--rig", default=None, help="rig file (default: the simulated rig)")
    ap.add_argument("--runs", type=int, default=5, help="runs of the scene (median reported)")
    ap.add_argument("--log-frames", type=int, default=20_000)
    ap.add_argument("--batch", type=int, default=10_000, help="frames per transaction (batched figure)")
    ap.add_argument("--quick", action="store_true", help="small logging sample (smoke test)")
    ap.add_argument("--instant", action="store_true",
                    help="also run the engine on instant in-process devices (its own cost per frame)")
    ap.add_argument("--compare-calls", type=int, default=5_000, help="calls per compare_frame timing")
    ap.add_argument("--viewers", type=int, default=0, metavar="N",
                    help="also compare the engine thread's CPU per frame with the live view and N "
                         "viewers in separate processes attached against none (the issue: N = 3)")
    ap.add_argument("--rigs", nargs="+", metavar="RIG",
                    help="only the per-rig figures: transactions per frame, the bus share of "
                         "the scan, the scan time against the plant's own limit, for each rig file")
    args = ap.parse_args(argv)
    n = 5_000 if args.quick else args.log_frames
    if args.rigs:
        print(f"machine: {machine()}")
        with tempfile.TemporaryDirectory() as d:
            return 0 if print_rigs(measure_rigs(args.scene, args.rigs, Path(d))) else 1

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
        lg = measure_logging(out, frames, samples, n, args.batch, 1 if args.quick else LOG_ROUNDS)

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
    how = "one round" if lg["rounds"] == 1 else f"median of {lg['rounds']} rounds"
    print(f"logging, one transaction per frame (the engine's path: log_frame, frame + "
          f"{lg['samples_per_frame']:.1f} settle samples, WAL, synchronous=NORMAL, {n} frames, "
          f"{how}): {lg['per_frame']:,.0f} frames/s (target >= "
          f"{LOG_TARGET_FPS:,})  {'PASS' if ok_log else 'FAIL'}")
    lo, hi = lg["per_frame_range"]
    print(f"  (rounds {lo:,.0f}-{hi:,.0f} frames/s; the median round's thread CPU "
          f"{lg['per_frame_cpu_s'] * 1e6:.1f} us/frame, i.e. "
          f"{1 / lg['per_frame_cpu_s']:,.0f} frames per CPU second)")
    print(f"logging, batched (not the engine's path: {args.batch} frames per transaction, no samples, "
          f"{n} frames, one round): {lg['batched']:,.0f} frames/s")
    cmp = measure_compare(args.scene, args.rig, 500 if args.quick else max(1, args.compare_calls))
    print(f"compare_frame per call on the scene's {cmp['frames']} frames (median of 5 x "
          f"{500 if args.quick else args.compare_calls} calls): scalar path {cmp['scalar'] * 1e6:.1f} us, "
          f"array path {cmp['array'] * 1e6:.1f} us ({cmp['array'] / cmp['scalar']:.1f}x); "
          f"dicts identical on {cmp['identical']} of {cmp['frames']} frames")
    ok_instant = True
    if args.instant:
        with tempfile.TemporaryDirectory() as d:
            per, logged = {}, {}
            for label, array_path in (("scalar", False), ("array", True)):
                per[label], *logged[label] = measure_instant(args.scene, args.rig, Path(d), runs,
                                                             array_path=array_path)
        for label in ("scalar", "array"):
            ts = per[label]
            f = max(ts[0].frames, 1)
            over = [t.overhead_s / f for t in ts]
            cpu = [t.cpu_s / f for t in ts]
            logs = [t.log_s / f for t in ts]
            med, mcpu = _median(over), _median(cpu)
            if label == "scalar":
                ok_instant = med <= INSTANT_TARGET_S
            tgt = f"(target <= {INSTANT_TARGET_S * 1e3:g} ms)"
            note = (f"{tgt}  {'PASS' if ok_instant else 'FAIL'}" if label == "scalar"
                    else "(for comparison: the comparison on the array path)")
            print(f"instant devices, comparison on the {label} path: engine's own time "
                  f"{med * 1e3:.3f} ms/frame {note}")
            print(f"  {f} frames, median of {len(ts)} runs: wall time of the engine thread less driver "
                  f"calls and clock waits, log commit included ({_median(logs) * 1e3:.3f} ms/frame of it); "
                  f"each run (ms/frame): " + ", ".join(f"{x * 1e3:.3f}" for x in sorted(over)))
            dev = _median([(t.device_s + t.wait_s) / f for t in ts])
            print(f"  engine thread CPU, first frame to last commit: {mcpu * 1e3:.3f} ms/frame, the instant "
                  f"devices' calls and the clock waits included (those take {dev * 1e3:.3f} ms/frame of wall "
                  f"time); free of the preemption by other processes the wall figure holds; each run: "
                  + ", ".join(f"{x * 1e3:.3f}" for x in sorted(cpu)))
        same = logged["scalar"] == logged["array"]
        print(f"  frames and events logged on the scalar path and on the array path: "
              f"{'identical' if same else 'DIFFERENT'} (every column but wall_time)")
        ok_instant = ok_instant and same
    ok_viewers = True
    if args.viewers > 0:
        with tempfile.TemporaryDirectory() as d:
            got = measure_viewers(args.scene, args.rig, Path(d), runs, args.viewers)
        none_cpu, with_cpu = (_median([c for c, _ in got[k]]) for k in ("none", "viewers"))
        none_out, with_out = (_median([o for _, o in got[k]]) for k in ("none", "viewers"))
        rel = with_cpu / none_cpu - 1.0
        ok_viewers = rel <= VIEWERS_TARGET
        modes = ", ".join(VIEWER_MODES[i % len(VIEWER_MODES)] for i in range(args.viewers))
        print(f"live view: engine thread CPU {none_cpu * 1e3:.3f} ms/frame with none attached, "
              f"{with_cpu * 1e3:.3f} ms/frame with {args.viewers} viewers in separate processes "
              f"({modes}): {rel * 100:+.1f} % (target within {VIEWERS_TARGET * 100:g} %)  "
              f"{'PASS' if ok_viewers else 'FAIL'}")
        print(f"  medians of {runs} runs each, alternating; outside driver calls "
              f"{none_out * 1e3:.3f} vs {with_out * 1e3:.3f} ms/frame; each run with none: "
              + ", ".join(f"{c * 1e3:.3f}" for c, _ in sorted(got["none"]))
              + "; with viewers: " + ", ".join(f"{c * 1e3:.3f}" for c, _ in sorted(got["viewers"]))
              + f"; updates dropped: {got['dropped_display']} by the run's display, "
              f"{got['dropped_viewers']} on the viewers' connections")
    return 0 if ok_over and ok_log and ok_instant and ok_viewers else 1


if __name__ == "__main__":
    sys.exit(main())
