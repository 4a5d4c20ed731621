"""The CiA 402 / CiA 406 drivers against the CANopen slaves: configuration over SDO, the
state machine walk, profile position handshake, homing, halt, one SYNC for both axes,
every injected fault mapped to its typed error or recovery, garbage on the bus, close."""
from __future__ import annotations

import itertools

import can
import pytest

from drivers.base import axis_statuses, read_encoders
from drivers.canopen import CanLink, Cia402Axis, Cia406Encoder
from drivers.errors import (ConfigurationError, DeviceDisconnected, DeviceError, DeviceFault,
                            DeviceTimeout, PortUnavailable, ProtocolError)
from fakes.canopen import CanopenRig, SlcanPtyBridge
from timebase.clock import SimClock
from fakes.faults import FaultInjector
from fakes.plant import Plant, PlantConfig

_ch = itertools.count()


@pytest.fixture
def plant():
    p = Plant(PlantConfig(), clock=SimClock(), seed=5)
    yield p
    p.close()


@pytest.fixture
def rig(plant):
    channel = f"drv-can-{next(_ch)}"
    faults = {n: FaultInjector(f"node {n}", seed=n) for n in (1, 2, 11, 12)}
    with CanopenRig(plant, channel=channel, faults=faults) as r:
        r.bus = {"interface": "virtual", "channel": channel, "sdo_timeout": 0.25, "pdo_timeout": 0.15}
        yield r


@pytest.fixture
def opened(rig, plant):
    """Open drivers on the rig's bus; all closed at the end."""
    devices = []

    def open_(cls, node_id, **cfg):
        name = f"{cls.__name__}-{node_id}"
        dev = cls.from_config({**rig.bus, "node_id": node_id, **cfg}, name=name, clock=plant.clock)
        devices.append(dev)
        return dev

    yield open_
    for dev in reversed(devices):
        dev.close()
    assert CanLink.open_links() == {}


def _settle(plant, axes, dt=0.01, n=300):
    for _ in range(n):
        st = axis_statuses(axes)
        if not any(s.moving for s in st):
            return st
        plant.clock.sleep(dt)
    raise AssertionError("axes still moving")


def test_open_maps_tpdo1_and_goes_operational(rig, opened):
    ax = opened(Cia402Axis, 1)
    enc = opened(Cia406Encoder, 11)
    drive, encoder = rig[1], rig[11]
    assert drive.nmt_state == "OPERATIONAL" and encoder.nmt_state == "OPERATIONAL"
    assert [drive.get_int(0x1A00, k) for k in range(drive.get_int(0x1A00, 0) + 1)] == [2, 0x60410010, 0x60640020]
    assert drive.get_int(0x1800, 1) == 0x181 and drive.get_int(0x1800, 2) == 1
    assert [encoder.get_int(0x1A00, k) for k in (0, 1)] == [1, 0x60040020]
    assert all(drive.get_int(0x1800 + n, 1) & 0x80000000 for n in (1, 2, 3))
    assert drive.get_int(0x6060) == 1  # profile position
    assert ax.link is enc.link


def test_both_axes_and_both_encoders_cost_one_sync_each(rig, opened, plant):
    ns, ew = opened(Cia402Axis, 1), opened(Cia402Axis, 2)
    e_ns, e_ew = opened(Cia406Encoder, 11), opened(Cia406Encoder, 12)
    ns.enable(), ew.enable()
    ns.move_to(12_000), ew.move_to(-7_000)
    syncs = ns.link.stats["sync"]
    st = axis_statuses([ns, ew])
    assert ns.link.stats["sync"] == syncs + 1
    assert all(s.moving and s.enabled for s in st)
    st = _settle(plant, [ns, ew])
    assert [s.position for s in st] == [12_000, -7_000]
    assert [plant.axes[r].position for r in ("ns", "ew")] == [12_000, -7_000]
    syncs = ns.link.stats["sync"]
    readings = read_encoders([e_ns, e_ew])
    assert ns.link.stats["sync"] == syncs + 1
    for r, reading in zip(("ns", "ew"), readings):
        expect = plant.axes[r].encoder_angle() * plant.axes[r].config.encoder_counts_per_rad
        # stamped when both encoders sampled, at the SYNC's receipt, before their TPDOs came
        assert abs(reading.counts - expect) < 8 and reading.t == readings[0].t < plant.clock.now()
    assert readings[1].counts < 0  # a negative angle reads as negative counts


def test_enable_walks_the_state_machine_and_move_handshakes(rig, opened, plant):
    ax = opened(Cia402Axis, 1, profile_velocity=20_000, profile_acceleration=100_000)
    assert rig[1].get_int(0x6081) == 20_000 and rig[1].get_int(0x6083) == 100_000
    assert ax.status().enabled is False
    ax.enable()
    assert rig[1].cw_log[-3:] == [0x06, 0x07, 0x0F]
    assert rig[1].state == "OPERATION ENABLED" and plant.axes["ns"].enabled
    n = len(rig[1].cw_log)
    sent = ax.link.transactions
    ax.move_to(4_000)
    # by RPDO1 (target, controlword): new set-point + immediate, left high until the next
    # set-point; one SYNC shows it acknowledged (statusword bit 12)
    assert rig[1].cw_log[n:] == [0x3F]
    assert ax.link.transactions - sent == 2
    assert rig[1].get_int(0x607A) == 4_000
    assert plant.axes["ns"].config.max_speed == 20_000
    sent = ax.link.transactions
    ax.move_to(2_000)
    assert rig[1].cw_log[-2:] == [0x2F, 0x3F]  # bit 4 low, then the new set-point's edge
    assert ax.link.transactions - sent == 3
    st = _settle(plant, [ax])
    assert st[0].position == 2_000
    ax.enable()  # already enabled: nothing written
    assert rig[1].cw_log[-1] == 0x3F


def test_move_refused_when_disabled_and_outside_limits(rig, opened, plant):
    ax = opened(Cia402Axis, 1)
    with pytest.raises(DeviceFault, match="SWITCH ON DISABLED, not OPERATION ENABLED"):
        ax.move_to(100)
    ax.enable()
    hi = plant.axes["ns"].config.soft_max_steps
    with pytest.raises(DeviceFault, match="internal limit") as info:
        ax.move_to(hi + 10)
    assert info.value.where == "node 1 0x607A:00"
    with pytest.raises(ConfigurationError, match="INTEGER32"):
        ax.move_to(2**31)


def test_stop_halts_and_next_move_goes_on(rig, opened, plant):
    ax = opened(Cia402Axis, 1)
    ax.enable()
    ax.move_to(80_000)
    plant.clock.sleep(0.2)
    ax.stop()
    assert rig[1].cw_log[-1] & 0x100
    st = _settle(plant, [ax])[0]
    assert 0 < st.position < 80_000 and st.enabled
    ax.move_to(1_000)
    assert _settle(plant, [ax])[0].position == 1_000


def test_home_and_disable(rig, opened, plant):
    ax = opened(Cia402Axis, 1, homing_method=17)
    assert rig[1].get_int(0x6098) == 17
    ax.enable()
    ax.move_to(6_000)
    _settle(plant, [ax])
    ax.home()
    assert rig[1].get_int(0x6060) == 6
    assert ax.status().moving
    st = _settle(plant, [ax], dt=0.05, n=400)[0]
    assert st.homed is True and st.position == 0 and plant.axes["ns"].homed
    ax.move_to(500)  # back to profile position on its own
    assert rig[1].get_int(0x6060) == 1
    assert _settle(plant, [ax])[0].position == 500
    ax.disable()
    st = ax.status()
    assert not st.enabled and rig[1].state == "READY TO SWITCH ON" and not plant.axes["ns"].enabled


def test_stall_gives_fault_then_enable_resets_it(rig, opened, plant):
    ax = opened(Cia402Axis, 1)
    ax.enable()
    ax.move_to(50_000)
    plant.clock.sleep(0.1)
    rig[1].faults.arm("stall")
    st = ax.status()
    assert st.fault == "stall" and not st.enabled and not st.moving
    with pytest.raises(DeviceFault) as info:
        ax.move_to(0)
    assert "0x8611" in str(info.value) and info.value.where == "node 1 EMCY 0x8611"
    ax.enable()  # fault reset, then the walk
    assert rig[1].state == "OPERATION ENABLED" and 0x80 in rig[1].cw_log
    assert ax.status().fault is None
    ax.move_to(0)
    assert _settle(plant, [ax])[0].position == 0


def test_emcy_fault_names_its_code(rig, opened):
    ax = opened(Cia402Axis, 1)
    ax.enable()
    rig[1].faults.emcy_code = 0x2310
    rig[1].faults.arm("emcy")
    with pytest.raises(DeviceFault, match=r"error code 0x2310") as info:
        ax.move_to(10)
    assert info.value.device == "Cia402Axis-1"
    assert ax.status().fault == "emcy 0x2310"
    enc = opened(Cia406Encoder, 11)
    rig[11].faults.emcy_code = 0xFF01
    rig[11].faults.arm("emcy")
    enc.link.sync([enc._cob], 0.2, 0)  # the EMCY rides along with the SYNC answer
    with pytest.raises(DeviceFault, match="0xFF01"):
        enc.read()
    assert isinstance(enc.read().counts, int)  # reported once


def test_sdo_abort_is_a_device_fault_naming_the_object(rig, plant):
    with pytest.raises(DeviceFault, match=r"SDO abort 0x06090030 \(Value range") as info:
        Cia402Axis({**rig.bus, "node_id": 1, "homing_method": 99}, name="x", clock=plant.clock)
    assert info.value.where == "node 1 0x6098:00"
    assert CanLink.open_links() == {}


@pytest.mark.parametrize("kind", ["no_answer", "drop"])
def test_lost_sdo_answer_is_retried(rig, opened, kind):
    ax = opened(Cia402Axis, 1, retries=1, sdo_timeout=0.1)
    rig[1].faults.arm(kind)
    retries = ax.link.stats["sdo_retries"]
    assert ax.statusword() & 0x4F == 0x40
    assert ax.link.stats["sdo_retries"] == retries + 1
    rig[1].faults.arm(kind, 2)
    with pytest.raises(DeviceTimeout, match=r"no SDO response in 0.1 s \(2 tries\)") as info:
        ax.statusword()
    assert info.value.where == "node 1 0x6041:00"


def test_garbled_sdo_answer_is_a_protocol_error_or_retried(rig, opened):
    ax = opened(Cia402Axis, 1, retries=0)
    rig[1].faults.arm("garble")
    with pytest.raises(ProtocolError, match="bad SDO response: Unexpected response 0xE"):
        ax.upload(0x1000)
    ax2 = opened(Cia402Axis, 2, retries=2)
    rig[2].faults.arm("garble")
    assert ax2.upload(0x1000) & 0xFFFF == 402


def test_latency_within_and_beyond_the_timeout(rig, opened):
    ax = opened(Cia402Axis, 1, sdo_timeout=0.3, retries=0)
    rig[1].faults.latency_s = 0.05
    rig[1].faults.arm("latency")
    assert ax.upload(0x1000) & 0xFFFF == 402
    enc = opened(Cia406Encoder, 11, sdo_timeout=0.05, retries=0, feedback="sdo")
    rig[11].faults.latency_s = 0.15
    rig[11].faults.arm("latency")
    with pytest.raises(DeviceTimeout, match="no SDO response"):
        enc.read()


def test_pdo_drop_and_garble_are_retried_and_counted(rig, opened, plant):
    ns, ew = opened(Cia402Axis, 1), opened(Cia402Axis, 2)
    stats = ns.link.stats
    rig[2].faults.arm("drop")
    st = axis_statuses([ns, ew])
    assert [s.position for s in st] == [plant.axes["ns"].position, plant.axes["ew"].position]
    assert stats["sync_retries"] == 1
    unexpected, bad = stats["unexpected"], stats["bad_length"]
    rig[1].faults.arm("garble")
    st = axis_statuses([ns, ew])
    assert stats["sync_retries"] == 2 and st[0].position == plant.axes["ns"].position
    assert stats["unexpected"] == unexpected + 1 and stats["bad_length"] == bad + 1
    rig[1].faults.arm("drop", 3)
    with pytest.raises(DeviceTimeout, match=r"no PDO after SYNC \(3 tries") as info:
        axis_statuses([ns, ew])
    assert info.value.device == "Cia402Axis-1" and info.value.where == "node 1 TPDO1 0x181"


def test_disconnected_node_times_out(rig, opened):
    ax = opened(Cia402Axis, 1, retries=1)
    enc = opened(Cia406Encoder, 11)
    rig[1].faults.arm("disconnect")
    with pytest.raises(DeviceTimeout, match="no SDO response"):
        ax.statusword()
    with pytest.raises(DeviceTimeout, match="no PDO after SYNC"):
        ax.status()
    assert isinstance(enc.read().counts, int)  # the rest of the bus goes on


def test_garbage_frames_never_crash_the_driver(rig, opened, plant):
    ax = opened(Cia402Axis, 1)
    enc = opened(Cia406Encoder, 11)
    junk = can.Bus(interface="virtual", channel=rig.bus["channel"])
    try:
        frames = [(0x7F3, b"\x01\x02"), (0x181, b""), (0x181, b"\xff" * 8), (0x081, b"\x01"),
                  (0x581, b"\x00"), (0x18B, b"\x00\x01"), (0x1FFFFFF, b"x" * 8), (0x701, b"")]
        for cob, data in frames:
            junk.send(can.Message(arbitration_id=cob, data=data, is_extended_id=cob > 0x7FF))
        ax.enable()
        ax.move_to(3_000)
        assert _settle(plant, [ax])[0].position == 3_000
        assert isinstance(enc.read().counts, int)
    finally:
        junk.shutdown()
    stats = ax.link.stats
    assert stats["unexpected"] >= 2 and stats["bad_length"] >= 3
    assert ax.link.network.notifier.exception is None


def test_wrong_device_absent_node_and_bad_config(rig, plant):
    with pytest.raises(ConfigurationError, match="not a CiA 402 device") as info:
        Cia402Axis({**rig.bus, "node_id": 11}, name="x", clock=plant.clock)
    assert info.value.where == "node 11 0x1000:00"
    with pytest.raises(DeviceTimeout) as info:
        Cia406Encoder({**rig.bus, "node_id": 40, "retries": 0}, name="y", clock=plant.clock)
    assert info.value.where == "node 40 0x1000:00"
    with pytest.raises(ConfigurationError, match="node_id"):
        Cia402Axis({**rig.bus}, name="z", clock=plant.clock)
    with pytest.raises(ConfigurationError, match="unknown key"):
        Cia402Axis({**rig.bus, "node_id": 1, "speed": 3}, name="z", clock=plant.clock)
    with pytest.raises(ConfigurationError, match="feedback"):
        Cia402Axis({**rig.bus, "node_id": 1, "feedback": "poll"}, name="z", clock=plant.clock)
    with pytest.raises(PortUnavailable, match=r"z \[interface/channel\]: cannot open CAN bus no-such-interface:x"):
        Cia402Axis({"interface": "no-such-interface", "channel": "x", "node_id": 1}, name="z")
    assert CanLink.open_links() == {}
    ax = Cia402Axis({**rig.bus, "node_id": 1}, name="a", clock=plant.clock)
    try:
        with pytest.raises(ConfigurationError, match="bit/s"):
            Cia402Axis({**rig.bus, "node_id": 2, "bitrate": 500_000}, name="b", clock=plant.clock)
        with pytest.raises(ConfigurationError, match="already open"):
            Cia402Axis({**rig.bus, "node_id": 1}, name="c", clock=plant.clock)
    finally:
        ax.close()
    assert CanLink.open_links() == {}


def test_close_stops_then_disables_and_later_calls_fail(rig, plant):
    ax = Cia402Axis({**rig.bus, "node_id": 1}, name="ns-drive", clock=plant.clock)
    ax.enable()
    ax.move_to(90_000)
    plant.clock.sleep(0.2)
    ax.close()
    ax.close()
    assert rig[1].state == "SWITCH ON DISABLED" and not plant.axes["ns"].moving
    assert 0 < plant.axes["ns"].position < 90_000
    cws = rig[1].cw_log
    assert cws[-2] & 0x100 and cws[-1] == 0x00  # halt, then disable voltage
    with pytest.raises(DeviceError, match="ns-drive"):
        ax.status()
    with pytest.raises(DeviceError, match="ns-drive"):
        ax.move_to(0)
    assert CanLink.open_links() == {}


def test_sdo_feedback_position_is_one_upload(rig, opened, plant):
    ax = opened(Cia402Axis, 1, feedback="sdo")
    ax.enable()
    ax.move_to(-2_500)
    for _ in range(300):
        if not ax.status().moving:
            break
        plant.clock.sleep(0.01)
    seq = rig[1].faults.seq
    assert ax.position() == -2_500
    assert rig[1].faults.seq == seq + 1


def test_encoder_range_wraps_to_signed_counts(rig, plant):
    channel = rig.bus["channel"]
    rig[11].store(0x6002, 0, 1 << 16)  # a lab set the total measuring range
    enc = Cia406Encoder({"interface": "virtual", "channel": channel, "node_id": 11}, name="e",
                        clock=plant.clock)
    try:
        v = enc.read().counts
        expect = plant.axes["ns"].encoder_counts()
        assert -(1 << 15) <= v < 1 << 15
        assert abs(((v - expect) + (1 << 15)) % (1 << 16) - (1 << 15)) <= 8
    finally:
        enc.close()


def test_driver_over_slcan_pty_pair(plant):
    """The whole path over python-can's slcan interface on a PTY pair (bench sim serve's way)."""
    with SlcanPtyBridge() as bridge:
        bus = can.Bus(interface="slcan", channel=bridge.a, sleep_after_open=0, bitrate=1_000_000)
        with CanopenRig(plant, bus=bus, drives={"ns": 1, "ew": 2}, encoders={"ns": 11}):
            cfg = {"interface": "slcan", "channel": bridge.b, "sdo_timeout": 1.0, "pdo_timeout": 1.0}
            ns = Cia402Axis({**cfg, "node_id": 1}, name="ns", clock=plant.clock)
            ew = Cia402Axis({**cfg, "node_id": 2}, name="ew", clock=plant.clock)
            enc = Cia406Encoder({**cfg, "node_id": 11}, name="enc", clock=plant.clock)
            try:
                ns.enable()
                ns.move_to(1_500)
                st = _settle(plant, [ns, ew])
                assert [s.position for s in st] == [1_500, plant.axes["ew"].position]
                assert isinstance(enc.read().counts, int)
            finally:
                for d in (enc, ew, ns):
                    d.close()


def test_can_benchmark_rows_and_wire_bound():
    """The benchmark section's arithmetic and row shape (its rates are measured, not tested)."""
    import importlib.util
    import pathlib
    path = pathlib.Path(__file__).parents[2] / "benchmarks" / "bus_can.py"
    spec = importlib.util.spec_from_file_location("bus_can_under_test", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.frame_bits(8) == 135 and mod.frame_bits(0) == 55 and mod.frame_bits(6) == 115
    assert mod.bound_tps([8, 8]) == pytest.approx(1e6 / 270)
    rows = mod.rows(seconds=0.04)
    assert [r["what"] for r in rows][0] == "SDO upload of position 0x6064"
    keys = {"bus", "what", "driver_tps", "raw_tps", "ratio", "wire_bound_tps", "achievable_over_bound"}
    for r in rows:
        assert keys <= set(r) and r["bus"] == "can" and r["driver_tps"] > 0 and r["raw_tps"] > 0
        assert r["ratio"] == pytest.approx(r["driver_tps"] / r["raw_tps"])
        assert r["achievable_over_bound"] == pytest.approx(r["driver_tps"] / r["wire_bound_tps"])
    assert CanLink.open_links() == {}


def test_lost_emcy_fault_code_is_read_from_0x603f(rig, opened):
    ax = opened(Cia402Axis, 1)
    ax.enable()
    with rig[1].lock:  # a fault whose EMCY frame was lost: state and 0x603F only
        rig[1]._leave_enabled()
        rig[1].state, rig[1].error_code = "FAULT", 0x8612
    assert ax.last_emcy is None
    assert ax.status().fault == "limit"


def test_stopped_node_is_woken_and_reconnect_after_disconnect(rig, opened):
    rig[1].node.nmt.state = "STOPPED"
    ax = opened(Cia402Axis, 1, retries=0)
    assert rig[1].nmt_state == "OPERATIONAL"
    rig[1].faults.arm("disconnect")
    with pytest.raises(DeviceTimeout):
        ax.status()
    rig[1].reconnect()
    assert ax.status().enabled is False


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_dead_receive_thread_is_a_disconnect(rig, opened):
    ax = opened(Cia402Axis, 1)
    bus = ax.link.network.bus

    def broken(timeout):
        raise ValueError("adapter sent garbage")

    bus._recv_internal = broken  # the receive thread dies on its next read
    ax.link.network.notifier._readers[0].join(timeout=2.0)
    with pytest.raises(DeviceDisconnected, match="receive thread stopped") as info:
        ax.statusword()
    assert info.value.where == "node 1 0x6041:00"
    with pytest.raises(DeviceDisconnected, match="receive thread stopped"):
        ax.status()


def test_encoder_ignores_stall_and_no_answer_on_sync_is_a_lost_pdo(rig, opened, plant):
    enc = opened(Cia406Encoder, 11, retries=0)
    rig[11].faults.arm("stall")
    assert isinstance(enc.read().counts, int) and plant.axes["ns"].fault is None
    rig[11].faults.arm("no_answer")
    with pytest.raises(DeviceTimeout, match="no PDO after SYNC"):
        enc.read()


def test_bad_values_and_broken_eds_are_configuration_errors(rig, plant, tmp_path):
    bad = tmp_path / "broken.eds"
    bad.write_text("[1000]\nParameterName=Device type\nDataType=zz\n")
    with pytest.raises(ConfigurationError, match="cannot read EDS") as info:
        Cia402Axis({**rig.bus, "node_id": 1, "eds": str(bad)}, name="x", clock=plant.clock)
    assert info.value.where == "eds"
    for key, value in (("sdo_timeout", "fast"), ("pdo_timeout", float("nan")), ("retries", -1),
                       ("state_timeout", float("nan")), ("poll_interval", -0.01)):
        with pytest.raises(ConfigurationError, match=rf"x \[{key}\]: must be") as info:
            Cia402Axis({**rig.bus, "node_id": 1, key: value}, name="x", clock=plant.clock)
        assert info.value.where == key
    with pytest.raises(ConfigurationError, match=r"x \[profile_velocity\]: must be an integer"):
        Cia402Axis({**rig.bus, "node_id": 1, "profile_velocity": "max"}, name="x", clock=plant.clock)
    assert CanLink.open_links() == {}


def test_state402_reads_every_statusword_and_walks_canopens_transition_table():
    from canopen.profiles.p402 import State402 as P402

    from drivers.canopen.cia402 import NEXT_TOWARD_ENABLED, SW_MASK, TRANSITIONS, State402, state_of
    assert {s.value for s in SW_MASK} == set(P402.SW_MASK)          # canopen's states, by name
    for state, (mask, bits) in SW_MASK.items():
        assert state_of(bits) is state and state_of(bits | (~mask & 0xFFFF)) is state
        assert f"{state}" == str(state) == state.value
    assert state_of(0x4F & 0x0A) is State402.UNKNOWN                  # 0x0A: no state's bits
    # the path enable() walks from SWITCH ON DISABLED, with the controlwords CiA 402-2 gives
    path, state = [], State402.SWITCH_ON_DISABLED
    while state is not State402.OPERATION_ENABLED:
        nxt = NEXT_TOWARD_ENABLED[state]
        path.append(TRANSITIONS[(state, nxt)])
        state = nxt
    assert path == [0x06, 0x07, 0x0F]                                  # shutdown, switch on, enable
    assert NEXT_TOWARD_ENABLED[State402.QUICK_STOP_ACTIVE] is State402.SWITCH_ON_DISABLED
    assert TRANSITIONS[(State402.FAULT, State402.SWITCH_ON_DISABLED)] == 0x80   # fault reset


def test_two_set_points_by_rpdo_cost_one_sync_to_confirm(rig, opened, plant):
    """move_axes: each drive's set-point by RPDO1 (target + controlword in one frame), then
    one SYNC whose TPDO1s show both acknowledged: three transactions for two first moves."""
    from drivers.base import move_axes

    ns, ew = opened(Cia402Axis, 1), opened(Cia402Axis, 2)
    ns.enable(), ew.enable()
    assert [rig[n].get_int(0x1600, k) for n in (1, 2) for k in (0, 1, 2)] == \
        [2, 0x607A0020, 0x60400010] * 2
    sent, syncs = ns.link.transactions, ns.link.stats["sync"]
    assert move_axes([ns, ew], [3_000, -4_000]) is True
    assert ns.link.transactions - sent == 3 and ns.link.stats["sync"] == syncs + 1
    assert [plant.axes[r].target for r in ("ns", "ew")] == [3_000, -4_000]
    st = _settle(plant, [ns, ew])
    assert [s.position for s in st] == [3_000, -4_000]


def test_a_lost_set_point_rpdo_is_sent_again(rig, opened, plant):
    """An RPDO has no answer: the confirming SYNC's statusword (no set-point acknowledge,
    drive enabled) shows it was not taken, and it is sent again (class verify), noted."""
    ax = opened(Cia402Axis, 1)
    ax.enable()
    net = ax.link.network
    real, dropped = net.send_message, []

    def lossy(can_id, data, remote=False):
        if can_id == 0x201 and not dropped:
            dropped.append(bytes(data))       # lost on the wire
            return
        real(can_id, data, remote)

    net.send_message = lossy
    try:
        ax.move_to(2_500)
    finally:
        net.send_message = real
    assert dropped and plant.axes["ns"].target == 2_500
    assert any("set-point 2500 not acknowledged" in n for n in ax.link.retry_notes)
    assert _settle(plant, [ax])[0].position == 2_500
