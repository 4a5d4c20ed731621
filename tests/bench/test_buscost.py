"""What the estimate charges per transaction (bench.scene.buscost), against timebase.wire and
the frames the drivers write: each figure worked out here from the bus's own rule."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

from bench.scene.buscost import MSG_ID_DIGITS, BusCost
from bench.scene.config import load_rig
from timebase.wire import TCP_LATENCY_S, rtu_frame_s, serial_s

ROOT = Path(__file__).resolve().parents[2]


def test_modbus_rtu_encoders_one_fc03_each_with_its_gaps():
    cost = BusCost(load_rig(ROOT / "rigs" / "sim-serial.toml"))
    # two units, each an FC03 of 2 registers: 8 bytes out, 9 back, each after its t3.5
    one = rtu_frame_s(8, 115200) + rtu_frame_s(9, 115200)
    assert cost.encoder_read() == pytest.approx(2 * one, rel=1e-12)
    assert one == pytest.approx(5.12e-3, abs=0.01e-3)   # the figure of timebase.wire's docstring


def test_zaber_chain_status_is_one_broadcast_answered_by_each_device():
    cost = BusCost(load_rig(ROOT / "rigs" / "sim-serial.toml"))
    out = len("/0 1  get pos:CC\n") + MSG_ID_DIGITS
    back = len("@01 1 00 OK IDLE -- 1234:CC\r\n") + len("@02 1 00 OK IDLE -- -56:CC\r\n")
    assert cost.status_poll((1234, -56)) == pytest.approx(serial_s(out + back, 115200), rel=1e-12)
    cmd = cost.move_commands((1234, -56))
    assert len(cmd) == 2 and cmd[0] == pytest.approx(
        serial_s(len("/1 1  move abs 1234:CC\n") + MSG_ID_DIGITS + len("@01 1 00 OK BUSY -- 0:CC\r\n"),
                 115200), rel=1e-12)


def test_modbus_tcp_costs_its_latency_per_transaction():
    cost = BusCost(load_rig(ROOT / "rigs" / "sim.toml"))
    assert cost.move_commands((10, 20)) == [TCP_LATENCY_S, TCP_LATENCY_S]   # one FC16 each
    assert cost.status_poll((10, 20)) == 2 * TCP_LATENCY_S                  # one mapped read each
    assert cost.encoder_read() == 2 * TCP_LATENCY_S


def test_a_links_latency_param_is_charged_once_per_transaction():
    dev = lambda **p: SimpleNamespace(driver="modbus-encoder", params={"profile": "briter_multiturn", **p})  # noqa: E731
    base = SimpleNamespace(bus="rtu", simulated=True, truth=None,
                           encoders={"ns": dev(unit=3), "ew": dev(unit=4)})
    slow = SimpleNamespace(bus="rtu", simulated=True, truth=None,
                           encoders={"ns": dev(unit=3, latency_s=0.016), "ew": dev(unit=4, latency_s=0.016)})
    assert BusCost(slow).encoder_read() - BusCost(base).encoder_read() == pytest.approx(0.032, rel=1e-9)


def test_can_sync_carries_every_nodes_tpdo_and_rpdo_set_points_are_frames():
    cost = BusCost(load_rig(ROOT / "rigs" / "sim-can.toml"))
    sync = cost.sync_s()
    # SYNC (0 bytes) + 2 drive TPDOs (6 bytes) + 2 encoder TPDOs (4 bytes): at least the
    # unstuffed bits, at most 20 % more, at 1 Mbit/s
    bits = (47 + 0) + 2 * (47 + 48) + 2 * (47 + 32)
    assert bits * 1e-6 <= sync <= 1.2 * bits * 1e-6
    assert cost.status_poll((0, 0)) == sync == cost.encoder_read()
    (move,) = cost.move_commands((100, -100))       # one batch: 4 RPDOs, no answer, no SYNC
    assert 4 * (47 + 48) * 1e-6 <= move <= 1.2 * 4 * (47 + 48) * 1e-6


def test_the_estimate_adds_the_bus_and_the_plan_reports_it():
    from bench.scene.config import load_scene
    from bench.scene.planner import make_plan

    rig = load_rig(ROOT / "rigs" / "sim-serial.toml")
    plan = make_plan(load_scene(ROOT / "scenes" / "point.toml"), rig)
    cost = BusCost(rig)
    fr = plan.frames[1]                                    # a repeat: no move, one poll
    # after the dwell a paired read: the ELCOMAT's command sent when the E/W encoder samples
    # (its second RTU request's end), its answer on its own line beside the encoders' read
    at = cost.truth_start_at()
    assert at == cost.encoder_sample_at()[1] == pytest.approx(2 * rtu_frame_s(8, 115200) + rtu_frame_s(9, 115200))
    paired = cost.paired_read(fr.ew, fr.ns)
    assert paired == max(cost.encoder_read(), at + cost.truth_read(fr.ew, fr.ns)) == at + cost.truth_read(fr.ew, fr.ns)
    assert paired < cost.encoder_read() + cost.truth_read(fr.ew, fr.ns)
    per_frame = (sum(cost.move_commands((fr.steps_ns, fr.steps_ew))) + cost.status_poll((fr.steps_ns, fr.steps_ew))
                 + paired)
    assert plan.bus_s == pytest.approx(len(plan.frames) * per_frame, rel=1e-9)
    assert plan.estimated_duration_s == pytest.approx(plan.slew_s + plan.settle_s + plan.bus_s, rel=1e-12)


# what the estimate's transaction model leaves out, per rig: nothing on Modbus TCP; on the
# Zaber line the message ids' digits (1 or 2, counted at their mean 1.9: a fifth of a byte a
# message); on CAN the stuff bits of the actual data (BusCost stuffs zeros: a few bits a frame)
# (measured up to 13 µs in nine frames) and a heartbeat now and then between a read's frames
# (the median of five reads is taken)
SLACK = {"sim": 1e-9, "sim-serial": 0.25 * serial_s(1, 115200), "sim-can": 15e-6}


@pytest.mark.parametrize("rig_name", ["sim", "sim-serial", "sim-can"])
def test_encoder_samples_and_move_starts_are_when_the_emulated_devices_act(rig_name):
    """The estimate's ring phase rests on when each encoder samples its position within one
    read of both, and when each drive starts its profile within the move commands
    (BusCost.encoder_sample_at, move_starts): the plant's own clock, seen from inside the
    emulators that the drivers talk to, must put them where BusCost does."""
    import numpy as np

    from bench.run.rig import open_rig
    from drivers.base import axis_statuses, move_axes, read_encoders

    cfg = load_rig(ROOT / "rigs" / f"{rig_name}.toml")
    cost, tol = BusCost(cfg), SLACK[rig_name]
    with open_rig(cfg) as rig:
        plant, clock = rig.sim.plant, rig.clock
        axes = [rig.axes[r] for r in ("ns", "ew")]
        for ax in axes:
            ax.enable()
            ax.home()
        while not all(s.homed and not s.moving for s in axis_statuses(axes)):
            clock.sleep(0.01)
        seen: list = []

        def spy(role, name):
            real = getattr(plant.axes[role], name)

            def call(*a):
                at = getattr(plant, "at_time", None)   # a CAN frame acts at its arrival time
                seen.append((role, clock.now() if at is None else at))
                return real(*a)
            setattr(plant.axes[role], name, call)

        def timed(action):
            """(seconds the action took, when each axis's spied call first came, from its start;
            a CAN drive acts when its RPDO reaches it, which the emulator may handle after the
            action returned: a status poll waits for that)"""
            seen.clear()
            t0 = clock.now()
            action()
            took = clock.now() - t0
            if not ({r for r, _t in seen} >= {"ns", "ew"}):
                axis_statuses(axes)
            first = {r: t - t0 for r, t in reversed(seen)}
            return took, first["ns"], first["ew"]

        for role in ("ns", "ew"):
            spy(role, "encoder_counts")
        reads = np.median([timed(lambda: read_encoders([rig.encoders["ns"], rig.encoders["ew"]]))
                           for _ in range(5)], axis=0)
        at = cost.encoder_sample_at()
        assert reads[0] == pytest.approx(cost.encoder_read(), abs=tol)
        assert tuple(reads[1:]) == pytest.approx(at, abs=tol)
        if rig_name == "sim-can":   # both latch on the SYNC's receipt (CiA 301 §7.2.2.2)
            assert 0.0 < at[0] == at[1] < cost.encoder_read()
        else:                       # in turn, each inside the read
            assert 0.0 < at[0] < at[1] < cost.encoder_read()
        for role in ("ns", "ew"):
            spy(role, "move_to")

        def move(targets):
            if not move_axes(axes, targets):
                for ax, t in zip(axes, targets):
                    ax.move_to(t)

        for i, targets in enumerate(((800, -600), (4000, -3000), (-2500, 1200))):
            took = timed(lambda: move(targets))
            while any(s.moving for s in axis_statuses(axes)):
                clock.sleep(0.01)
            if i == 0:
                continue    # the first after homing also sets the drives' mode (CANopen: SDOs)
            starts = cost.move_starts(targets)
            assert took[0] == pytest.approx(sum(cost.move_commands(targets)), abs=tol)
            assert took[1:] == pytest.approx(starts, abs=tol)
            # CANopen: the RPDOs alone, the ew drive starting as its last one arrives
            assert 0.0 < starts[0] < starts[1] <= sum(cost.move_commands(targets))
