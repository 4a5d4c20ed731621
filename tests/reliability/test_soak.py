"""Soak: 10 000 frames on the default simulated rig (Modbus TCP drives and encoders, ELCOMAT
truth sensor) in simulated time, with 1 % of every device's transactions swallowed by its
emulator (``no_answer``, a fault every driver retries). Checked: the run completes; every
injected fault shows up as a "retry" event naming its device; memory (RSS and Python's
allocated blocks) grows by less than 10 % from the first to the last thousand frames; the
number of threads, sockets/PTYs and CAN buses is the same at frame 1000 and at the end, and
nothing is left once the rig is closed.

Speed: a grid of 10 x 10 small frames repeated 100 times, dwell 0, and the engine sleeping
through the whole predicted move profile (``predict_margin=1.0``: one status poll per frame).
Timeouts are 30 ms (Modbus) and 100 ms (ELCOMAT), with 5 retries, so that about 790 swallowed
requests cost about 30 s of real time; on a loaded machine a late answer can also time out, so
a device may show a few more retries than faults injected (never fewer).
"""
from __future__ import annotations

import os
import resource
import sys
import threading
from collections import Counter

import pytest

import bench.run.rig as bench_rig
from bench.cli.exits import exit_code
from bench.model.roles import DEVICE_ROLES as ROLES
from bench.run.engine import EngineOptions
from bench.run.session import run_scene
from bench.store.runlog import RunLog
from reliability_harness import rig_text

FRAMES = 10_000
RATE = 0.01
SAMPLE_EVERY = 100
MODBUS_TIMEOUT = 0.03   # s: short, so that the swallowed requests cost little real time ...
ELCOMAT_TIMEOUT = 0.1
RETRIES = 5             # ... and more tries, so that a loaded machine's slow moment is not fatal

SCENE = f"""
name = "soak"
description = "10 x 10 grid of 0.1 deg frames, {FRAMES // 100} repeats, dwell 0"
[mirror]
mode = "planar"
[region]
kind = "grid"
ew_min_deg = -0.5
ew_max_deg = 0.5
ns_min_deg = -0.5
ns_max_deg = 0.5
points_ew = 10
points_ns = 10
[frame]
ew_deg = 0.1
ns_deg = 0.1
[scan]
repeats = {FRAMES // 100}
[settle]
kind = "dwell"
dwell_s = 0.0
[lost_steps]
threshold_counts = 400
action = "abort"
[criteria]
max_urad = 1000.0
"""


def soak_rig() -> str:
    """The default simulated rig with short timeouts and 1 % no_answer on every device."""
    repl = {f"unit = {u} }}": f"unit = {u}, timeout = {MODBUS_TIMEOUT}, retries = {RETRIES} }}"
            for u in (1, 2, 3, 4)}
    repl["[truth]\ndriver = \"elcomat\"\nparams = {}"] = (
        f"[truth]\ndriver = \"elcomat\"\nparams = {{ timeout = {ELCOMAT_TIMEOUT}, retries = {RETRIES} }}")
    text = rig_text("sim", **repl)
    for role in ROLES:
        text += f"\n[faults.{role}]\nno_answer = {RATE}\n"
    return text


def _fds() -> int:
    n = 0
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        n += target.startswith(("socket:", "/dev/pts", "/dev/ptmx"))
    return n


def _can_buses() -> int:
    mod = sys.modules.get("can.interfaces.virtual")
    return sum(len(v) for v in getattr(mod, "channels", {}).values()) if mod else 0


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()


def _cause(message: str) -> str:
    for cause in ("no answer", "write not done"):
        if f"]: {cause} within" in message:
            return cause
    return message


@pytest.mark.slow
def test_soak_10000_frames_with_one_percent_faults(tmp_path, monkeypatch, record_property):
    (tmp_path / "soak.toml").write_text(SCENE)
    (tmp_path / "rig.toml").write_text(soak_rig())
    threads0, fds0, can0 = threading.active_count(), _fds(), _can_buses()
    cap: dict = {"n": 0, "samples": []}
    open_rig, log_frame = bench_rig.open_rig, RunLog.log_frame

    def open_hook(cfg, **kw):
        cap["rig"] = open_rig(cfg, **kw)
        return cap["rig"]

    def log_hook(self, run_id, rec, samples=()):
        log_frame(self, run_id, rec, samples)
        cap["n"] += 1
        if cap["n"] % SAMPLE_EVERY == 0:
            cap["samples"].append((cap["n"], _rss_bytes(), sys.getallocatedblocks(),
                                   threading.active_count(), _fds(), _can_buses()))

    monkeypatch.setattr(bench_rig, "open_rig", open_hook)
    monkeypatch.setattr(RunLog, "log_frame", log_hook)
    res = run_scene(tmp_path / "soak.toml", rig_path=tmp_path / "rig.toml", out_dir=tmp_path / "out",
                    options=EngineOptions(predict_margin=1.0, handle_signals=False))
    monkeypatch.undo()

    assert (res.status, exit_code(res), res.frames_logged) == ("completed", 0, FRAMES), res.line()
    with RunLog(tmp_path / "out" / "runlog.sqlite") as log:
        assert log.frame_count(res.run_id) == FRAMES
        assert len(log.done_keys(res.run_id)) == FRAMES          # each frame exactly once
        events = log.events(res.run_id)
        assert log.integrity_check() == "ok"

    # every injected fault is in the log: one retry event per swallowed request, per device
    rig = cap["rig"]
    injected = Counter()
    for role in ROLES:
        inj = rig.sim.faults[role]
        assert {r.kind for r in inj.log} <= {"no_answer"}
        injected[role] = sum(1 for r in inj.log if r.device == inj.device)
    transactions = sum(rig.sim.faults[r].seq for r in ROLES)
    total = sum(injected.values())
    assert total == pytest.approx(RATE * transactions, rel=0.15)   # 1 % of transactions
    assert total > 500
    retries = Counter(e["message"].split(" [")[0] for e in events if e["kind"] == "retry")
    assert set(retries) == set(ROLES), retries
    for role in ROLES:
        assert retries[role] >= injected[role], (role, retries[role], injected[role])
        assert retries[role] - injected[role] <= 5 + 0.1 * injected[role], (role, retries, injected)
    assert {e["kind"] for e in events} == {"baseline", "retry"}
    # ... and each is a timeout (a swallowed request, or a late answer on a loaded machine)
    causes = Counter(_cause(e["message"]) for e in events if e["kind"] == "retry")
    assert set(causes) <= {"no answer", "write not done"}, causes

    # memory: the last thousand frames against the first thousand
    s = cap["samples"]
    assert len(s) == FRAMES // SAMPLE_EVERY
    first = [x for x in s if x[0] <= 1000]
    last = [x for x in s if x[0] > FRAMES - 1000]
    for col, what in ((1, "RSS"), (2, "allocated blocks")):
        a = sum(x[col] for x in first) / len(first)
        b = sum(x[col] for x in last) / len(last)
        record_property(f"{what} growth", f"{(b - a) / a:+.2%}")
        assert b < 1.10 * a, f"{what} grew from {a:.0f} to {b:.0f}"
    # no thread, port or bus accumulates during the run (a reconnect after each timeout) ...
    at_1000 = next(x for x in s if x[0] == 1000)
    assert s[-1][3:] == at_1000[3:], (at_1000, s[-1])
    assert max(x[4] for x in s) <= at_1000[4] + 1
    # ... and none is left once the rig is closed
    assert (threading.active_count(), _fds(), _can_buses()) == (threads0, fds0, can0)

    t = res.timing
    record_property("frames", t.frames)
    record_property("wall_s", round(t.wall_s, 2))
    record_property("per_frame_ms", round(1e3 * t.wall_s / t.frames, 3))
    record_property("overhead_per_frame_ms", round(1e3 * t.overhead_s / t.frames, 3))
    record_property("injected_faults", total)
    print(f"\nsoak: {t.frames} frames in {t.wall_s:.1f} s ({1e3 * t.wall_s / t.frames:.2f} ms/frame; "
          f"device {1e3 * t.device_s / t.frames:.2f}, log {1e3 * t.log_s / t.frames:.2f}, controller "
          f"overhead {1e3 * t.overhead_s / t.frames:.3f} ms/frame); {total} faults in "
          f"{transactions} transactions; injected {dict(injected)}; retry events {dict(retries)}; "
          f"causes {dict(causes)}")
