"""A reading's time is when the device sampled, not when its answer arrived (issue 12,
capture): on each bus, against the fakes on a SimClock, the driver's ``t`` equals the instant
the fake read the plant (recorded by wrapping the fake's own read of the plant) within 1 µs,
and a reading taken while the plant moves at a constant rate carries the counts of the
plant's encoder at ``t``."""
from __future__ import annotations

import itertools

import pytest

from drivers.base import axis_statuses, read_encoders
from drivers.canopen import CanLink, Cia402Axis, Cia406Encoder
from drivers.modbus import ModbusAxis, ModbusEncoder
from fakes.canopen import CanopenRig
from fakes.modbus_server import ModbusEmulator
from fakes.plant import AxisConfig, Plant, PlantConfig
from timebase.clock import SimClock
from timebase.wire import can_frame_s

US = 1e-6
_ch = itertools.count()


def _quiet_axis() -> AxisConfig:
    # noise off, the resonance well damped: at cruise the encoder angle is a straight line in t
    return AxisConfig(encoder_noise_counts=0.0, damping=0.9)


@pytest.fixture
def plant():
    p = Plant(PlantConfig(ns=_quiet_axis(), ew=_quiet_axis()), clock=SimClock(), seed=3)
    yield p
    p.close()


def _cruise(plant, targets=(("ns", 90_000), ("ew", -90_000))):
    """Both axes on long moves, past their acceleration and the resonance's transient."""
    for role, target in targets:
        plant.axes[role].enable()
        plant.axes[role].move_to(target)
    plant.clock.sleep(0.3)
    for role, _ in targets:
        ax = plant.axes[role]
        assert ax.moving and abs(ax.velocity) == ax.config.max_speed


def _record(clock, fn, log):
    """``fn`` wrapped to note the clock time of each call in ``log``."""
    def wrapped(*args, **kwargs):
        log.append(clock.now())
        return fn(*args, **kwargs)
    return wrapped


def _expected_counts(plant, role, t_ref, angle_ref, t):
    """The plant's encoder counts at ``t`` on a cruise that was at ``angle_ref`` at ``t_ref``."""
    ax = plant.axes[role]
    cfg = ax.config
    angle = angle_ref + ax.velocity / cfg.steps_per_rad * (t - t_ref)
    n = cfg.encoder_counts_per_rev
    return (round(angle * cfg.encoder_counts_per_rad) + n // 2) % n - n // 2


def _references(plant, roles):
    t = plant.clock.now()
    return t, {r: plant.axes[r].encoder_angle() for r in roles}


def _moved_counts(plant, role, dt):
    ax = plant.axes[role]
    return abs(ax.velocity) / ax.config.steps_per_rad * dt * ax.config.encoder_counts_per_rad


# -- Modbus: TCP and RTU (PTY) ----------------------------------------------------------------
UNITS = {1: ("leadshine-cs2rs", "ns"), 5: ("briter-multiturn", "ns"), 6: ("briter-multiturn", "ew"),
         8: ("dual-encoder", ("ns", "ew"))}


@pytest.fixture(params=["tcp", "rtu"])
def modbus(request, plant):
    # a latency on each transport, so that its share before and after the device is tested
    with ModbusEmulator(plant, UNITS, transport=request.param, latency_s=0.004) as emu:
        devs = []

        def open_(cls, unit, profile, **cfg):
            d = cls.from_config({"port": emu.address, "unit": unit, "profile": profile,
                                 "latency_s": 0.004, **cfg}, name=f"{profile}@{unit}",
                                clock=plant.clock)
            devs.append(d)
            return d
        yield emu, open_
        for d in reversed(devs):
            d.close()


def test_modbus_batch_each_unit_stamped_when_it_read(modbus, plant):
    emu, open_ = modbus
    _cruise(plant)
    sampled = {5: [], 6: []}
    for unit, log in sampled.items():
        model = emu.models[unit]
        model.read_registers = _record(plant.clock, model.read_registers, log)
    b0, b1 = open_(ModbusEncoder, 5, "briter_multiturn"), open_(ModbusEncoder, 6, "briter_multiturn")
    read_encoders([b0, b1])                             # the plan compiled, the link warm
    t_ref, ref = _references(plant, ("ns", "ew"))
    for log in sampled.values():
        log.clear()
    r0, r1 = read_encoders([b0, b1])
    arrived = plant.clock.now()
    assert len(sampled[5]) == len(sampled[6]) == 1       # one read per unit
    assert r0.t == pytest.approx(sampled[5][0], abs=US) and r1.t == pytest.approx(sampled[6][0], abs=US)
    assert r1.t - r0.t > 1e-3                            # the second unit's request follows the first answer
    assert arrived - r1.t > 1e-3                         # not the answer's arrival
    for r, role in ((r0, "ns"), (r1, "ew")):
        assert abs(r.counts - _expected_counts(plant, role, t_ref, ref[role], r.t)) <= 1
        # stamping at the arrival would be this many counts off: the check above can fail
        assert _moved_counts(plant, role, arrived - r.t) > 100


def test_modbus_two_channels_of_one_read_share_its_time(modbus, plant):
    emu, open_ = modbus
    _cruise(plant)
    log: list[float] = []
    emu.models[8].read_registers = _record(plant.clock, emu.models[8].read_registers, log)
    d0 = open_(ModbusEncoder, 8, "dual_encoder_interface", channel=0)
    d1 = open_(ModbusEncoder, 8, "dual_encoder_interface", channel=1)
    t_ref, ref = _references(plant, ("ns", "ew"))
    log.clear()
    r0, r1 = read_encoders([d0, d1])
    assert len(log) == 1 and r0.t == r1.t == pytest.approx(log[0], abs=US)
    for r, role in ((r0, "ns"), (r1, "ew")):
        assert abs(r.counts - _expected_counts(plant, role, t_ref, ref[role], r.t)) <= 1


def test_modbus_axis_status_stamped_when_the_drive_read(modbus, plant):
    emu, open_ = modbus
    ax = open_(ModbusAxis, 1, "leadshine_cs2rs")
    ax.enable()
    ax.move_to(90_000)
    plant.clock.sleep(0.3)
    log: list[float] = []
    emu.models[1].read_registers = _record(plant.clock, emu.models[1].read_registers, log)
    ax.status()                                          # address mapping written, plan compiled
    log.clear()
    st = axis_statuses([ax])[0]
    assert st.moving and len(log) == 1 and st.t == pytest.approx(log[0], abs=US)
    assert plant.clock.now() - st.t > 1e-3


def test_modbus_stamp_survives_a_retry(modbus, plant):
    emu, open_ = modbus
    log: list[float] = []
    emu.models[5].read_registers = _record(plant.clock, emu.models[5].read_registers, log)
    enc = open_(ModbusEncoder, 5, "briter_multiturn", timeout=0.2)
    enc.read()
    log.clear()
    emu.faults[5].arm("no_answer")                # the first request unanswered, then re-sent
    r = enc.read()
    assert len(log) == 1 and r.t == pytest.approx(log[0], abs=US)


# -- CANopen: SYNC + TPDO, and SDO upload -----------------------------------------------------
@pytest.fixture
def can_rig(plant):
    channel = f"stamps-can-{next(_ch)}"
    with CanopenRig(plant, channel=channel, latency_s=0.0003) as rig:
        devs = []

        def open_(cls, node_id, **cfg):
            d = cls.from_config({"interface": "virtual", "channel": channel, "node_id": node_id,
                                 "latency_s": 0.0003, "sdo_timeout": 0.25, "pdo_timeout": 0.15,
                                 **cfg}, name=f"{cls.__name__}-{node_id}", clock=plant.clock)
            devs.append(d)
            return d
        yield rig, open_
        for d in reversed(devs):
            d.close()
    assert CanLink.open_links() == {}


def _record_positions(rig, plant):
    logs = {}
    for role, slave in rig.encoders.items():
        logs[role] = []
        slave.position_value = _record(plant.clock, slave.position_value, logs[role])
    return logs


def test_can_sync_both_encoders_share_the_sync_receipt(can_rig, plant):
    rig, open_ = can_rig
    e_ns, e_ew = open_(Cia406Encoder, 11), open_(Cia406Encoder, 12)
    _cruise(plant)
    logs = _record_positions(rig, plant)
    t_ref, ref = _references(plant, ("ns", "ew"))
    r_ns, r_ew = read_encoders([e_ns, e_ew])
    arrived = plant.clock.now()
    # each encoder sampled once, both at the SYNC's receipt: sent at t_ref, after the link's
    # latency and the SYNC frame's wire time (timebase.wire)
    assert len(logs["ns"]) == len(logs["ew"]) == 1 and logs["ns"] == logs["ew"]
    assert logs["ns"][0] == pytest.approx(t_ref + 0.0003 + can_frame_s(0x80, b"", 1_000_000), abs=US)
    assert r_ns.t == r_ew.t == pytest.approx(logs["ns"][0], abs=US)
    assert rig.encoders["ns"].sync_sampled_t == pytest.approx(r_ns.t, abs=US)
    for r, role in ((r_ns, "ns"), (r_ew, "ew")):
        assert abs(r.counts - _expected_counts(plant, role, t_ref, ref[role], r.t)) <= 1
    # the two TPDOs after the sampling: stamping at the arrival would be this far off
    assert arrived - r_ns.t > 150e-6 and _moved_counts(plant, "ew", arrived - r_ew.t) > 50


def test_can_single_encoder_read_by_sync(can_rig, plant):
    rig, open_ = can_rig
    enc = open_(Cia406Encoder, 12)
    _cruise(plant)
    logs = _record_positions(rig, plant)
    t_ref, ref = _references(plant, ("ew",))
    r = enc.read()
    assert len(logs["ew"]) == 1 and r.t == pytest.approx(logs["ew"][0], abs=US)
    assert abs(r.counts - _expected_counts(plant, "ew", t_ref, ref["ew"], r.t)) <= 1


def test_can_sdo_upload_stamped_when_the_encoder_read(can_rig, plant):
    rig, open_ = can_rig
    enc = open_(Cia406Encoder, 11, feedback="sdo")
    _cruise(plant)
    logs = _record_positions(rig, plant)
    t_ref, ref = _references(plant, ("ns",))
    r = enc.read()
    arrived = plant.clock.now()
    assert len(logs["ns"]) == 1 and r.t == pytest.approx(logs["ns"][0], abs=US)
    assert arrived - r.t > 100e-6                        # the answer frame's wire time
    assert abs(r.counts - _expected_counts(plant, "ns", t_ref, ref["ns"], r.t)) <= 1


def test_can_drive_status_stamped_at_the_sync_receipt(can_rig, plant):
    rig, open_ = can_rig
    ns, ew = open_(Cia402Axis, 1), open_(Cia402Axis, 2)
    enc = open_(Cia406Encoder, 11)
    ns.enable(), ew.enable()
    ns.move_to(20_000), ew.move_to(-20_000)
    enc.read()                  # the encoder's TPDO is a cycle's last frame: the bus is idle after it
    t0 = plant.clock.now()
    st = axis_statuses([ns, ew])
    r = enc.read()
    assert st[0].t == st[1].t == pytest.approx(t0 + 0.0003 + can_frame_s(0x80, b"", 1_000_000), abs=US)
    assert st[0].t < r.t                                  # the encoder's own, later SYNC
