"""Fault matrix: every fault kind each emulator honours, on every protocol, injected mid-scan
(armed on the device's FaultInjector after 3 of 15 frames are logged) during a real
``bench scan`` on the simulated rigs, gives the outcome written in ``MATRIX`` below, the
same table as in RELIABILITY.md:

* ``retried``  the driver re-sent the request; the run completes, exit 0, and the run log
  holds one "retry" event naming the device and the failure;
* ``absorbed`` nothing for anyone to retry (an answer late but inside the timeout, a lost PDO
  nobody waited for, a bit flip in a format without checksum); the run completes, no event;
* ``aborted``  a typed DeviceError, the axes stopped (checked on the plant), the run marked
  aborted with the error as its reason, exit 3 from ``bench scan``, and the run log keeps
  exactly the 3 frames done before the fault.
"""
from __future__ import annotations

from dataclasses import dataclass

import pytest

import drivers.errors as derr
from fakes.canopen import SDO_FAULTS
from fakes.elcomat import FAULT_KINDS as ELCOMAT_KINDS
from fakes.faults import KINDS
from fakes.modbus_server import RTU_FAULTS, TCP_FAULTS
from fakes.zaber import FAULT_KINDS as ZABER_KINDS
from reliability_harness import BOX_FRAMES, ROOT, Arm, rig_text, run_scan, scene_text

AFTER = 3  # frames logged before the fault is armed


@dataclass(frozen=True)
class Cell:
    protocol: str
    rig: str
    role: str
    kind: str
    outcome: str      # retried | absorbed | aborted
    error: str = ""   # aborted: DeviceError subclass; the reason contains ``text``
    text: str = ""    # retried: in the retry event; aborted: in the reason
    stop_failed: bool = False  # aborted: the link is gone, so the engine's stop cannot reach the drives
    latency_s: float = 0.05    # latency: how late (s); well inside every timeout unless said
    after: int = AFTER         # frames logged before the fault is armed
    why: str = ""     # what happens, in words (RELIABILITY.md)


# fmt: off
MATRIX = (
    # Modbus TCP: the default rig (drives, encoders and ELCOMAT); faults on drive unit 1
    Cell("Modbus TCP", "sim", "axis.ns", "latency", "absorbed", why="answer 0.05 s late, inside the 0.3 s timeout"),
    Cell("Modbus TCP", "sim", "axis.ns", "no_answer", "retried", text="no answer within 0.3 s", why="timeout; the move's status read back shows it did not run, so it is sent again"),
    Cell("Modbus TCP", "sim", "axis.ns", "garble", "retried", text="no valid frame", why="garbled MBAP header: ProtocolError, status read back, move sent again"),
    Cell("Modbus TCP", "sim", "axis.ns", "exception", "aborted", "DeviceFault", "exception response 4 (device failure)", why="the drive refused the move (exception 4): final, not retried"),
    Cell("Modbus TCP", "sim", "axis.ns", "disconnect", "aborted", "DeviceDisconnected", "lost or cannot be opened", True, why="socket closed, reconnects refused: the stop cannot be sent either (stop_failed events); the drive's own comms watchdog must stop it"),
    Cell("Modbus TCP", "sim", "axis.ns", "stall", "aborted", "DeviceFault", "axis reports fault 'alarm'", why="the drive's alarm bit on the next status poll"),
    Cell("Modbus TCP", "sim", "encoder.ns", "no_answer", "retried", text="encoder.ns [unit 3, holding 0x0000..0x0001 (position)]: no answer", why="reads are idempotent: re-read"),
    Cell("Modbus TCP", "sim", "encoder.ns", "exception", "aborted", "DeviceFault", "encoder.ns [unit 3, holding 0x0000..0x0001 (position)]: exception response 4", why="the encoder refused the read"),
    # Modbus RTU: the encoders of the serial rig (Zaber axes), and a drive on the RTU variant of sim
    Cell("Modbus RTU", "sim-serial", "encoder.ns", "latency", "absorbed", why="answer 0.05 s late, inside the 0.3 s timeout"),
    Cell("Modbus RTU", "sim-serial", "encoder.ns", "no_answer", "retried", text="no answer within 0.3 s", why="re-read"),
    Cell("Modbus RTU", "sim-serial", "encoder.ns", "garble", "retried", text="no valid frame", why="CRC fails: ProtocolError, re-read"),
    Cell("Modbus RTU", "sim-serial", "encoder.ns", "bad_crc", "retried", text="no valid frame", why="CRC fails: ProtocolError, re-read"),
    Cell("Modbus RTU", "sim-serial", "encoder.ns", "exception", "aborted", "DeviceFault", "exception response 4", why="the encoder refused the read"),
    Cell("Modbus RTU", "sim-serial", "encoder.ns", "disconnect", "aborted", "DeviceDisconnected", "encoder.ns", why="PTY closed for good; the Zaber axes are on their own port and are stopped"),
    Cell("Modbus RTU", "sim-rtu", "axis.ns", "stall", "aborted", "DeviceFault", "axis reports fault 'alarm'", why="the drive's alarm bit on the next status poll"),
    # Zaber ASCII: axis ns of the serial rig
    Cell("Zaber ASCII", "sim-serial", "axis.ns", "latency", "absorbed", why="reply 0.05 s late, inside the 0.5 s timeout"),
    Cell("Zaber ASCII", "sim-serial", "axis.ns", "no_answer", "retried", text="axis.ns [move abs", why="timeout; move abs is idempotent: sent again"),
    Cell("Zaber ASCII", "sim-serial", "axis.ns", "garble", "retried", text="axis.ns [move abs", why="checksum or format fails: ProtocolError, sent again"),
    Cell("Zaber ASCII", "sim-serial", "axis.ns", "bad_crc", "retried", text="checksum mismatch", why="sent again"),
    Cell("Zaber ASCII", "sim-serial", "axis.ns", "exception", "retried", text="rejected AGAIN", why="RJ AGAIN: not executed, sent again"),
    Cell("Zaber ASCII", "sim-serial", "axis.ns", "disconnect", "aborted", "DeviceDisconnected", "port lost", True, why="the daisy chain's port is gone: neither axis can be told to stop (stop_failed)"),
    Cell("Zaber ASCII", "sim-serial", "axis.ns", "stall", "aborted", "DeviceFault", "flag FS (stall)", why="stall flag FS in the reply"),
    # CANopen: CiA 402 drive node 1 and CiA 406 encoder node 3 on the virtual CAN bus
    Cell("CANopen", "sim-can", "axis.ns", "latency", "absorbed", why="SDO answer 0.05 s late, inside the 0.3 s timeout"),
    Cell("CANopen", "sim-can", "axis.ns", "no_answer", "retried", text="SYNC 0x080: no PDO from axis.ns", why="mid-scan the drive is polled by SYNC (set-points by RPDO): its TPDO1 not sent, SYNC sent again"),
    Cell("CANopen", "sim-can", "axis.ns", "drop", "retried", text="SYNC 0x080: no PDO from axis.ns", why="the drive's TPDO1 lost: SYNC sent again"),
    Cell("CANopen", "sim-can", "axis.ns", "garble", "retried", text="SYNC 0x080: no PDO from axis.ns", why="unused identifier and a short TPDO1 (counted, ignored): SYNC sent again"),
    Cell("CANopen", "sim-can", "axis.ns", "emcy", "aborted", "DeviceFault", "axis reports fault 'stall'", why="EMCY 0x8611 (stall) takes the drive to Fault: set-points go by RPDO, so the next status poll shows it"),
    Cell("CANopen", "sim-can", "axis.ns", "disconnect", "aborted", "DeviceTimeout", "no PDO after SYNC (3 tries", True, why="the node falls silent (bus-off): 3 SYNCs without its PDO, the stop cannot reach it"),
    Cell("CANopen", "sim-can", "axis.ns", "stall", "aborted", "DeviceFault", "axis reports fault 'stall'", why="following error: Fault + EMCY 0x8611, on the next status poll"),
    Cell("CANopen", "sim-can", "encoder.ns", "latency", "retried", text="SYNC 0x080: no PDO from", latency_s=0.15, why="0.15 s late: the node holds up the bus past the 0.1 s PDO timeout (3 tries): SYNC sent once more"),
    Cell("CANopen", "sim-can", "encoder.ns", "no_answer", "absorbed", why="on a SYNC: a TPDO nobody waited for (that SYNC polled the drives)"),
    Cell("CANopen", "sim-can", "encoder.ns", "drop", "absorbed", why="a TPDO nobody waited for (that SYNC polled the drives)"),
    Cell("CANopen", "sim-can", "encoder.ns", "garble", "absorbed", why="unused identifier and a short TPDO nobody waited for: counted, ignored"),
    Cell("CANopen", "sim-can", "encoder.ns", "emcy", "aborted", "DeviceFault", "encoder EMCY 0x8611", why="encoder alarm: the next reading fails"),
    Cell("CANopen", "sim-can", "encoder.ns", "disconnect", "aborted", "DeviceTimeout", "no PDO after SYNC (3 tries", why="the node falls silent: 3 SYNCs without its PDO"),
    Cell("CANopen", "sim-can", "encoder.ns", "stall", "absorbed", why="an encoder has no motor: nothing happens"),
    # ELCOMAT: the truth sensor of the default rig
    Cell("ELCOMAT", "sim", "truth", "latency", "absorbed", why="answer 0.05 s late, inside the 0.5 s timeout"),
    Cell("ELCOMAT", "sim", "truth", "no_answer", "retried", text="truth [a]: no answer within 0.5 s", why="measurement asked again"),
    Cell("ELCOMAT", "sim", "truth", "garble", "retried", text="truth [a]: malformed measurement", why="armed after frame 4, this flip broke a number (a digit became '='): ProtocolError, measurement asked again; the format has no checksum, so a flip into another digit passes unseen (known weakness of the format: armed after frame 3, on that answer's digits, it does)", after=4),
    Cell("ELCOMAT", "sim", "truth", "exception", "aborted", "DeviceFault", "no valid X and Y measurement", why="status 'no reflection': final"),
    Cell("ELCOMAT", "sim", "truth", "disconnect", "aborted", "DeviceDisconnected", "port lost", why="PTY gone; the axes are on Modbus and are stopped"),
)
# fmt: on

SUPPORTED = {"Modbus TCP": TCP_FAULTS, "Modbus RTU": RTU_FAULTS, "Zaber ASCII": ZABER_KINDS,
             "CANopen": SDO_FAULTS, "ELCOMAT": ELCOMAT_KINDS}


def test_matrix_covers_every_kind_each_emulator_honours():
    for proto, kinds in SUPPORTED.items():
        assert set(kinds) <= set(KINDS)
        covered = {c.kind for c in MATRIX if c.protocol == proto}
        assert covered == set(kinds), f"{proto}: missing {set(kinds) - covered}"
    assert {c.kind for c in MATRIX} == set(KINDS)


def matrix_row(c: Cell) -> str:
    """The RELIABILITY.md row of a cell."""
    if c.outcome == "aborted":
        what = f"aborted, exit 3: {c.error} \"{c.text}\"" + ("; stop_failed events" if c.stop_failed else "")
    elif c.outcome == "retried":
        what = f"retried, run completes: retry event \"{c.text}\""
    else:
        what = "absorbed, run completes, no event"
    return (f"| {c.kind} | {c.protocol} ({c.role}, rig {c.rig}) | {what}; {c.why} | "
            f"`test_fault_matrix.py::test_fault_mid_scan[{c.protocol}-{c.role}-{c.kind}]` |")


def test_reliability_md_holds_the_matrix():
    text = (ROOT / "RELIABILITY.md").read_text()
    missing = [matrix_row(c) for c in MATRIX if matrix_row(c) not in text]
    assert not missing, "RELIABILITY.md lacks rows:\n" + "\n".join(missing)


@pytest.mark.parametrize("cell", MATRIX, ids=lambda c: f"{c.protocol}-{c.role}-{c.kind}")
def test_fault_mid_scan(cell: Cell, tmp_path, monkeypatch):
    res = run_scan(tmp_path, monkeypatch, scene_text(), rig_text(cell.rig),
                   Arm(cell.role, cell.kind, after=cell.after, latency_s=cell.latency_s))
    injected = [(r.kind, r.device) for r in res.injected]
    assert [k for k, _ in injected] == [cell.kind], injected   # exactly the one armed fault
    assert res.planned == BOX_FRAMES
    assert not any(res.moving_after_stop.values()), res.moving_after_stop
    assert set(res.moving_after_stop) == {"ns", "ew"}
    retries = res.kinds("retry")
    if cell.outcome in ("retried", "absorbed"):
        assert (res.code, res.status, res.reason) == (0, "completed", None), res.stderr
        assert len(res.frames) == BOX_FRAMES
        assert not res.kinds("fault") and not res.kinds("abort")
        if cell.outcome == "retried":
            # one re-sent request per fault; a late answer (latency) that outlasts the timeout
            # twice on a loaded machine may cost a second re-send, never more
            most = 2 if cell.kind == "latency" else 1
            assert 1 <= len(retries) <= most, retries
            assert all(cell.text in r["message"] for r in retries), retries
        else:
            assert retries == []
        return
    # aborted: typed error, exit 3 from bench scan, reason in the log, frames before it kept
    assert res.code == 3, res.stdout + res.stderr
    assert res.status == "aborted"
    assert issubclass(res.error_type, getattr(derr, cell.error)), res.error_type
    assert res.error_type is not derr.DeviceError and issubclass(res.error_type, derr.DeviceError)
    assert res.reason.startswith("device fault: ") and cell.text in res.reason, res.reason
    assert [e["message"] for e in res.kinds("abort")] == [res.reason]
    assert [e["message"] for e in res.kinds("fault")] == [res.reason.removeprefix("device fault: ")]
    assert f"run 1 aborted: {res.reason}" in res.stderr
    assert len(res.frames) == cell.after
    assert [(f["repeat"], f["idx"]) for f in res.frames] == [(0, i) for i in range(cell.after)]
    assert all(f["truth_err_urad"] is not None for f in res.frames)
    stop_failed = res.kinds("stop_failed")
    if cell.stop_failed:   # the faulted axis at least; the other too when it shares the link
        assert stop_failed and stop_failed[0]["message"].startswith("ns: axis.ns"), stop_failed
    else:
        assert stop_failed == [], stop_failed


def test_fault_mid_move_stops_both_axes_short_of_the_target(tmp_path, monkeypatch):
    """The matrix faults land between moves; this one lands while both axes run (the engine
    polling from the start of the move): a drive exception on the first status poll of frame
    4, and both plant axes must come to rest by decelerating, far short of the frame's target."""
    import bench.run.rig as bench_rig
    from bench.run.engine import EngineOptions
    from bench.run.session import run_scene
    from bench.store.runlog import RunLog

    (tmp_path / "scene.toml").write_text(scene_text())
    (tmp_path / "rig.toml").write_text(rig_text("sim"))
    cap: dict = {}
    open_rig = bench_rig.open_rig

    def open_hook(cfg, **kw):
        rig = cap["rig"] = open_rig(cfg, **kw)
        ew, calls = rig.axes["ew"], []
        move_to = ew.move_to

        def armed(steps):
            calls.append(steps)
            if len(calls) == 5:     # frame 4
                cap["from"], cap["target"] = rig.sim.plant.axes["ew"].position, steps
            move_to(steps)
            if len(calls) == 5:     # 20 ms into the move, the next status poll fails
                # the drive acted half the link's latency before the answer came back (a TCP
                # round trip: the request's half, the action, the answer's half)
                cap["t0"] = rig.clock.now() - ew.link.latency_s / 2
                cap["latency"] = ew.link.latency_s
                rig.clock.sleep(0.02)
                cap["v"] = rig.sim.plant.axes["ew"].velocity
                rig.sim.faults["axis.ns"].arm("exception")
        stop = ew.stop

        def stopped():
            stop()
            cap.setdefault("t1", rig.clock.now() - ew.link.latency_s / 2)  # the drive acted on the stop
        ew.move_to, ew.stop = armed, stopped
        return rig

    finish = RunLog.finish

    def finish_hook(self, run_id, status, reason=None):   # after the engine's stop, before close
        ew = cap["rig"].sim.plant.axes["ew"]
        cap["stop_target"], cap["moving"] = ew.target, ew.moving
        return finish(self, run_id, status, reason)

    monkeypatch.setattr(bench_rig, "open_rig", open_hook)
    monkeypatch.setattr(RunLog, "finish", finish_hook)
    res = run_scene(tmp_path / "scene.toml", rig_path=tmp_path / "rig.toml", out_dir=tmp_path / "out",
                    options=EngineOptions(predict_moves=False, handle_signals=False))
    monkeypatch.undo()
    from bench.cli.exits import exit_code

    assert (exit_code(res), res.status, res.frames_logged) == (3, "aborted", 4)
    assert "exception response 4" in res.reason and res.reason.startswith("device fault: axis.ns")
    plant = cap["rig"].sim.plant
    assert not plant.axes["ns"].moving and not plant.axes["ew"].moving
    assert not any(e["kind"] == "stop_failed" for e in RunLog(res.log_path).events(res.run_id))
    # along a row only ew moves far (1 deg optical = 0.48 deg of the mirror); 20 ms after the
    # move's answer (20.5 ms after the drive took it: TCP's 1 ms latency is a round trip, half
    # of it after the action) it runs at 8200 steps/s (400 000 steps/s²). The failing poll and
    # the stop cost their wire time (a few ms of TCP latency), so the drive acts on the stop
    # tau after the move's start: a*tau²/2 steps out, and its ramp turns it round to rest as
    # far again (a*tau²), not at the frame's target
    start, target = cap["from"], cap["target"]
    assert target - start == pytest.approx(1706, abs=5), (start, target)
    assert cap["latency"] == pytest.approx(0.001)       # timebase.wire.TCP_LATENCY_S, the default
    assert cap["v"] == pytest.approx(400_000 * (0.02 + cap["latency"] / 2), rel=1e-6)
    tau = cap["t1"] - cap["t0"]
    assert 0.02 < tau < 0.03, tau
    assert cap["stop_target"] - start == pytest.approx(400_000 * tau ** 2, abs=2), \
        (start, cap["stop_target"], target, tau)
    assert cap["moving"]   # (still on its stop ramp when the run ends)
    # closing halts it at once, somewhere on that ramp
    assert 200_000 * tau ** 2 - 2 <= plant.axes["ew"].position - start <= cap["stop_target"] - start
