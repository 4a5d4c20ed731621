"""The live view's parts without a server: the display never blocks the engine, viewers drop
(counted) and get a fresh snapshot, the view's state, the bind rule, the file door."""
from __future__ import annotations

import asyncio
import json
import math
import time

import pytest

from bench.errors import InputError
from bench.live import hub
from bench.live.follow import FileDoor
from bench.live.hub import RESYNC, Channel, LiveDisplay, Viewer
from bench.live.state import LiveState, frame_view
from bench.run import events as ev
from bench.run.state import RunState


def _frame_event(i: int) -> ev.FrameCompared:
    rec = {"repeat": 0, "idx": i, "kind": "image", "target_ew": 0.01 * i, "target_ns": -0.01,
           "enc_err_urad": 10.0 + i, "truth_err_urad": None, "t_read": 0.5 * i,
           "wall_time": 1000.0 + i, "enc_counts_ns": 5, "enc_counts_ew": -5}
    return ev.FrameCompared(0.5 * i, 0, i, rec, [], 10.0 + i, i + 1, 100)


def test_the_display_never_waits_for_its_sender_it_drops_and_counts():
    ch = Channel(1)
    d = LiveDisplay(ch, run_row=lambda *a: {}, maxsize=3)
    try:
        with ch.lock:  # the sender is stuck publishing (a stalled consumer)
            t0 = time.perf_counter()
            for i in range(20):
                d(_frame_event(i))
            took = time.perf_counter() - t0
            assert took < 0.05, f"20 events took {took:.3f} s on the engine thread"
            # at most the queue's 3 and the one the sender holds were kept
            assert 16 <= d.dropped <= 17
        d.close()
        # the sender, released, told the viewers what was dropped
        assert ch.state.dropped == d.dropped
        assert len(ch.state.frames) == 20 - d.dropped
    finally:
        d.close()


def test_the_sender_serialises_each_event_once_off_the_engine_thread(monkeypatch):
    import threading

    seen = []
    real = hub.dumps

    def counting(obj):
        seen.append(threading.current_thread().name)
        return real(obj)

    monkeypatch.setattr(hub, "dumps", counting)
    ch = Channel(1)
    d = LiveDisplay(ch, run_row=lambda *a: {})
    for i in range(5):
        d(_frame_event(i))
    d(ev.StateChanged(3.0, RunState.RUNNING, RunState.PAUSED))
    d.close()
    # the five frames went out as one update (the sender's batch), then the state: each
    # serialised once, on the sender thread
    assert seen == ["live-view sender"] * 2 and ch.published == 2
    assert ch.state.state == "paused" and len(ch.state.frames) == 5


def test_a_full_viewer_loses_its_queue_counted_and_is_sent_a_snapshot():
    async def go():
        v = Viewer(maxsize=3)
        for i in range(3):
            v.offer(f"u{i}")
        v.offer("u3")  # full: what it holds is stale, a snapshot replaces it
        assert v.dropped == 4
        assert v.queue.qsize() == 1 and v.queue.get_nowait() is RESYNC
        v.offer("u4")
        assert v.queue.get_nowait() == "u4"

    asyncio.run(go())


def test_the_state_applies_updates_and_a_snapshot_shows_them():
    s = LiveState()
    s.apply({"type": "run", "run": {"id": 3}, "plan": {"frames": []}, "seq": 1})
    s.apply({"type": "state", "state": "running", "seq": 2})
    s.apply({"type": "frames", "frames": [frame_view(_frame_event(i).record) for i in range(3)],
             "seq": 3})
    s.apply({"type": "events", "events": [{"kind": "pause", "text": "<b>x</b>", "t": 1, "w": 2}],
             "seq": 4})
    snap = json.loads(json.dumps(s.snapshot()))
    assert snap["seq"] == 4 and snap["state"] == "running" and len(snap["frames"]) == 3
    assert snap["latest"]["i"] == 2 and snap["events"][0]["text"] == "<b>x</b>"
    s.apply({"type": "finished", "finished": {"status": "completed"}, "seq": 5})
    assert s.snapshot()["state"] == "finished"


def test_a_frame_is_judged_on_the_truth_sensor_when_it_has_one_and_nan_is_not_json():
    rec = _frame_event(1).record | {"truth_err_urad": 55.0}
    assert frame_view(rec)["e"] == 55.0 and frame_view(rec)["ee"] == 11.0
    v = frame_view(_frame_event(1).record | {"enc_err_urad": math.nan})
    assert v["e"] is None
    assert math.isclose(frame_view(rec)["ew"], math.degrees(0.01))
    json.dumps(v, allow_nan=False)


def test_bind_defaults_to_loopback_on_a_free_port_and_refuses_other_addresses_unless_asked():
    from bench.live.server import parse_bind

    assert parse_bind(None, allow_remote=False) == ("127.0.0.1", 0)
    assert parse_bind("localhost:8123", allow_remote=False) == ("127.0.0.1", 8123)
    assert parse_bind("[::1]:0", allow_remote=False) == ("::1", 0)
    assert parse_bind("127.0.0.5", allow_remote=False) == ("127.0.0.5", 0)
    with pytest.raises(InputError, match="--allow-remote"):
        parse_bind("0.0.0.0:8000", allow_remote=False)
    assert parse_bind("0.0.0.0:8000", allow_remote=True) == ("0.0.0.0", 8000)
    for bad in ("127.0.0.1:http", "127.0.0.1:70000", "some.host:80"):
        with pytest.raises(InputError):
            parse_bind(bad, allow_remote=True)


def test_the_file_door_makes_and_removes_the_control_files_and_cleans_up_what_it_made(tmp_path):
    door = FileDoor(tmp_path)
    assert door.act("resume")[0] is False  # no PAUSE file: nothing this door can release
    assert door.act("pause")[0] and (tmp_path / "PAUSE").exists()
    assert door.act("resume")[0] and not (tmp_path / "PAUSE").exists()
    assert door.act("stop")[0] and (tmp_path / "STOP").exists()
    (tmp_path / "PAUSE").touch()  # someone else's: not this door's to remove
    door.release()
    assert not (tmp_path / "STOP").exists() and (tmp_path / "PAUSE").exists()


def test_a_real_run_with_a_stuck_sender_is_not_slowed_and_the_view_recovers_from_the_log(tmp_path):
    """The sender is held (its channel locked) for a whole simulated scan: the run completes,
    the display dropped and counted, and once released the sender re-reads the log, so the
    view has every frame."""
    from bench.live.follow import reread_update, run_row
    from bench.run.engine import EngineOptions
    from bench.run.session import run_scene
    from tests.live.conftest import ROOT

    ch = Channel()
    d = LiveDisplay(ch, run_row=run_row, reread=reread_update, maxsize=4)
    try:
        with ch.lock:
            res = run_scene(ROOT / "scenes" / "full_disk.toml", out_dir=tmp_path,
                            options=EngineOptions(handle_signals=False), displays=[d])
            assert res.status == "completed" and d.dropped > 0
            assert res.dropped_updates >= d.dropped  # the result counts what the displays dropped
        d.close()
    finally:
        d.close()
    assert ch.state.dropped == d.dropped
    assert len(ch.state.frames) == res.frames_planned == 98
    assert ch.state.run is not None and ch.state.run["id"] == res.run_id


def test_the_map_gets_where_the_planner_left_candidates_out():
    """The full disk's plan leaves out the candidates that see only space: the live view's plan
    places each one (off the Earth disk), beside the planned frames."""
    from pathlib import Path

    from bench.live.state import plan_view
    from bench.model import earth
    from bench.scene.config import DEFAULT_RIG_NAME, input_text, load_rig, load_scene
    from bench.scene.planner import make_plan

    root = Path(__file__).resolve().parents[2]
    scene_path = root / "scenes" / "full_disk.toml"
    plan = make_plan(load_scene(scene_path), load_rig(None))
    assert plan.left_out == len(plan.left_out_at) > 0
    view = plan_view({"scene_path": str(scene_path), "scene_text": input_text(scene_path),
                      "rig_path": DEFAULT_RIG_NAME, "rig_text": ""})
    assert view["left_out"] == len(view["left_out_at"]) == plan.left_out, view.get("error")
    limb_deg = math.degrees(math.asin(earth.WGS84_A / earth.GEO_RADIUS))
    planned = {(round(f[3], 5), round(f[4], 5)) for f in view["frames"]}
    for ew, ns in view["left_out_at"]:
        assert (ew, ns) not in planned
        assert math.hypot(ew, ns) > limb_deg * 0.9  # out by the limb, not inside the disk
