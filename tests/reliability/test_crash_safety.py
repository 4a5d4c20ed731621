"""Crash safety: a real ``bench scan`` process on the simulated rig is killed with SIGKILL at
seeded random moments (after a random number of logged frames plus a random sub-frame
delay, so kills land in homing, moves, settling and commits); after every kill the run log
passes ``PRAGMA integrity_check``, holds no half-written frame, and ``bench scan --resume``
carries the run on until it completes with every planned frame logged exactly once."""
from __future__ import annotations

import os
import random
import re
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from bench.store.runlog import FRAME_COLUMNS
from bench.store.schema import SWEEP_COLUMNS

ROOT = Path(__file__).resolve().parents[2]
SCENE = Path(__file__).resolve().parent / "scenes" / "crash_box.toml"
SEED = 20261212
MIN_KILLS = 20
KILLS_PER_RUN = 4
# Columns a logged frame of this scene must always have (Earth landing points are only
# defined for geostationary scenes; this one is a box on the bench screen; the window figures
# only for continuous sweeps; this one is step-stare).
OPTIONAL = {"enc_ground_km", "truth_ground_km", *SWEEP_COLUMNS}
REQUIRED = [c for c in FRAME_COLUMNS if c not in OPTIONAL]
RUN_LINE = re.compile(r"^run (\d+): ", re.M)


def _planned_keys() -> set[tuple[int, int]]:
    from bench.scene.config import load_rig, load_scene
    from bench.scene.planner import make_plan

    plan = make_plan(load_scene(SCENE), load_rig(None))
    return {(int(f.repeat), int(f.index)) for f in plan.frames}


def _frame_count(db_path: Path, run_id: int) -> int:
    db = sqlite3.connect(f"file:{db_path}?mode=ro", uri=True, timeout=5.0)
    try:
        return db.execute("SELECT COUNT(*) FROM frames WHERE run_id = ?", (run_id,)).fetchone()[0]
    finally:
        db.close()


def _scan(out: Path, tag: str, resume: int | None, kill_after: int | None, delay: float):
    """Run ``bench scan`` (or ``--resume``); with ``kill_after``, SIGKILL it ``delay`` s after
    the run has ``kill_after`` frames logged. Returns (run id or None, return code, stdout)."""
    args = [sys.executable, "-m", "bench.cli", "scan", str(SCENE), "--out", str(out)]
    if resume is not None:
        args += ["--resume", str(resume)]
    so, se = out / f"{tag}.out", out / f"{tag}.err"
    with open(so, "w") as fo, open(se, "w") as fe:
        p = subprocess.Popen(args, cwd=ROOT, stdout=fo, stderr=fe)
    run_id = None
    deadline = time.monotonic() + 60.0
    try:
        while kill_after is not None and p.poll() is None and time.monotonic() < deadline:
            if run_id is None:
                m = RUN_LINE.search(so.read_text())
                run_id = int(m.group(1)) if m else None
            if run_id is not None and _frame_count(out / "runlog.sqlite", run_id) >= kill_after:
                time.sleep(delay)
                os.kill(p.pid, signal.SIGKILL)
                break
            time.sleep(0.002)
        rc = p.wait(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    text = so.read_text()
    if run_id is None:
        m = RUN_LINE.search(text)
        run_id = int(m.group(1)) if m else None
    return run_id, rc, text + se.read_text()


def _check_log(db_path: Path, run_id: int, planned: set) -> dict:
    """Integrity, no half-written frame, no duplicate; returns {(repeat, idx): count}."""
    db = sqlite3.connect(str(db_path))
    try:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        rows = db.execute(f"SELECT repeat, idx, {', '.join(REQUIRED)} FROM frames "
                          "WHERE run_id = ?", (run_id,)).fetchall()
        counts: dict = {}
        for r in rows:
            key = (r[0], r[1])
            counts[key] = counts.get(key, 0) + 1
            missing = [c for c, v in zip(REQUIRED, r[2:]) if v is None]
            assert not missing, f"frame {key} half-written: NULL {missing}"
        assert set(counts) <= planned, f"frames outside the plan: {set(counts) - planned}"
        assert all(n == 1 for n in counts.values()), \
            f"duplicated frames: {[k for k, n in counts.items() if n > 1]}"
        # settle samples go in the frame's own transaction: every frame has them, the last
        # one is the reading the frame logged, and no sample is left without its frame
        samples = db.execute("SELECT repeat, idx, counts_ns, counts_ew FROM samples "
                             "WHERE run_id = ? ORDER BY rowid", (run_id,)).fetchall()
        last: dict = {}
        per: dict = {}
        for rep, idx, a, b in samples:
            last[(rep, idx)] = (a, b)
            per[(rep, idx)] = per.get((rep, idx), 0) + 1
        assert set(per) == set(counts), f"samples without frame {set(per) - set(counts)}, " \
                                        f"frames without samples {set(counts) - set(per)}"
        enc = {(r[0], r[1]): r[2:] for r in db.execute(
            "SELECT repeat, idx, enc_counts_ns, enc_counts_ew FROM frames WHERE run_id = ?",
            (run_id,))}
        assert all(last[k] == tuple(enc[k]) for k in counts)
        assert all(per[k] >= 2 for k in counts)
        return counts
    finally:
        db.close()


def _status(db_path: Path, run_id: int) -> tuple[str, int, int]:
    db = sqlite3.connect(str(db_path))
    try:
        st, planned = db.execute("SELECT status, planned_frames FROM runs WHERE id = ?",
                                 (run_id,)).fetchone()
        resumed = db.execute("SELECT COUNT(*) FROM events WHERE run_id = ? AND kind = 'resumed'",
                             (run_id,)).fetchone()[0]
        return st, planned, resumed
    finally:
        db.close()


@pytest.mark.slow
def test_sigkill_at_seeded_moments_then_resume_logs_every_frame_once(tmp_path):
    planned = _planned_keys()
    n_planned = len(planned)
    assert n_planned == 36
    rng = random.Random(SEED)
    out = tmp_path / "out"
    out.mkdir()
    db = out / "runlog.sqlite"
    kills, mid_run, runs, finished_early, after_end = 0, 0, 0, 0, 0
    moments = []
    while mid_run < MIN_KILLS:
        runs += 1
        assert runs <= 12, f"only {mid_run} kills landed mid-run in {runs - 1} runs"
        run_id, logged, resumes = None, 0, 0
        for step in range(KILLS_PER_RUN + 1):
            last = step == KILLS_PER_RUN
            # kill after 0 .. half the remaining frames are logged (0: in homing / start-up),
            # then 0 .. 30 ms more: about two frames' worth, so the kill lands anywhere in one
            target = None if last else min(
                n_planned - 1, logged + rng.randint(0, max(1, (n_planned - logged) // 2)))
            if (runs, step) == (1, 0):
                # the first kill lands in start-up / homing for sure: which later draws come
                # up depends on where earlier kills landed, i.e. on the machine's load
                target = 0
            delay = rng.uniform(0.0, 0.03)
            resumes += run_id is not None
            rid, rc, text = _scan(out, f"r{runs}s{step}", run_id, target, delay)
            assert "Traceback" not in text, text
            if run_id is None:
                assert rid is not None, text
                run_id = rid
            assert rid == run_id, text
            if rc == -signal.SIGKILL:
                kills += 1
                moments.append((target, round(delay, 4)))
                counts = _check_log(db, run_id, planned)
                assert len(counts) >= logged, f"run {run_id} lost frames: {logged} -> {len(counts)}"
                assert len(counts) >= (target or 0)
                logged = len(counts)
                if _status(db, run_id)[0] == "completed":
                    after_end += 1  # the kill landed after the last frame (closing the rig)
                    break
                assert _status(db, run_id)[0] == "running"  # killed: nobody could mark it
                mid_run += 1
                continue
            # not killed: the (resumed) run went to its end and judged its frames
            assert rc in (0, 1), f"exit {rc}: {text}"
            finished_early += not last
            break
        counts = _check_log(db, run_id, planned)
        assert sorted(counts) == sorted(planned) and sum(counts.values()) == n_planned
        status, planned_frames, resumed = _status(db, run_id)
        assert (status, planned_frames, resumed) == ("completed", n_planned, resumes)
    print(f"{kills} kills ({mid_run} mid-run) in {runs} runs ({after_end} after the last frame, {finished_early} "
          f"resumes finished before their kill): {moments}")
    assert mid_run >= MIN_KILLS
    # the seeded moments spread over the run: start-up / homing, the middle and the end
    targets = [t for t, _ in moments]
    assert min(targets) == 0 and max(targets) >= n_planned // 2, moments


def test_a_log_killed_while_its_schema_was_created_opens_and_completes_it(tmp_path):
    """SIGKILL during the very first open (tables created one statement at a time) leaves
    some tables and not others; the next open must finish the schema, not trust it."""
    from bench.store.runlog import RunLog
    from bench.store.schema import SCHEMA

    path = tmp_path / "runlog.sqlite"
    db = sqlite3.connect(str(path), isolation_level=None)
    db.execute("PRAGMA journal_mode=WAL")
    statements = [s for s in SCHEMA.split(";") if s.strip()]
    for stmt in statements[:2]:  # meta and runs exist, frames/samples/events do not
        db.execute(stmt)
    db.close()
    with RunLog(path) as log:
        rid = log.start_run(scene_path="s.toml", scene_text="x", rig_text="r", planned_frames=1)
        assert log.log_frame(rid, {"repeat": 0, "idx": 0, "kind": "image"}, [(0.0, 1, 2)])
        log.event(rid, "note", "after a half-made schema")
        assert (log.frame_count(rid), len(log.samples(rid)), len(log.events(rid))) == (1, 1, 1)
        assert log.integrity_check() == "ok"
