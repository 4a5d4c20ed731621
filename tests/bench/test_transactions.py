"""Bus transactions per frame of the full disk (dwell settle) on each simulated rig: every
link counted where its requests are written (the truth sensor included), over the logged
frames (the issue's target: at most 8), and the moves confirmed by one status poll each."""
from __future__ import annotations

from pathlib import Path

import pytest

import bench.run.motion as motion
from bench.run.engine import EngineOptions
from bench.run.session import run_scene

ROOT = Path(__file__).resolve().parents[2]
TARGET = 8.0


@pytest.mark.parametrize("rig", ["sim", "sim-serial", "sim-can"])
def test_full_disk_transactions_per_frame(rig, tmp_path, monkeypatch):
    # sim-can: four RPDOs (no answer, no confirming SYNC), the arrival SYNC, the encoders'
    # SYNC and the truth reading make 7 a frame before enabling and homing
    polls = []
    real = motion.axis_statuses
    monkeypatch.setattr(motion, "axis_statuses", lambda axes: polls.append(1) or real(axes))
    res = run_scene(ROOT / "scenes" / "full_disk.toml", rig_path=ROOT / "rigs" / f"{rig}.toml",
                    out_dir=tmp_path, options=EngineOptions(handle_signals=False))
    assert res.status == "completed"
    t = res.timing
    assert t.frames == 98 and t.bus_transactions is not None
    assert all(n is not None for n in t.link_requests.values())
    # homing polled at home_poll_s, then one poll per move: at most a few dozen beyond 98
    assert 98 <= len(polls) <= 98 + 30, len(polls)
    per_frame = t.bus_transactions / t.frames
    assert per_frame <= TARGET, t.link_requests


def test_sim_can_full_disk_is_the_same_run_twice(tmp_path):
    """The CANopen set-points are RPDOs nobody answers, so the emulated drives act when each
    frame has reached them on the rig's clock, not when their thread gets to it: two runs of
    the full disk log the same frames to the last bit (every column but the wall time), the
    same summary and the same bus counts."""
    import sqlite3

    def run(name):
        res = run_scene(ROOT / "scenes" / "full_disk.toml", rig_path=ROOT / "rigs" / "sim-can.toml",
                        out_dir=tmp_path / name, options=EngineOptions(handle_signals=False))
        assert res.status == "completed" and res.frames_logged == 98
        db = sqlite3.connect(res.log_path)
        try:
            cols = [c[1] for c in db.execute("pragma table_info(frames)") if c[1] != "wall_time"]
            frames = db.execute(f"select {', '.join(cols)} from frames order by repeat, idx").fetchall()
        finally:
            db.close()
        # the link names hold the run's own PTY path and bus channel: by kind
        bus = sorted((n.split("@")[0].split(":")[0], v) for n, v in res.timing.link_requests.items())
        return frames, res.summary, bus

    first, second = run("a"), run("b")
    assert len(first[0]) == 98
    assert first == second
