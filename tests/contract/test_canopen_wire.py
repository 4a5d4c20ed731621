"""Wire time on the plant's clock: each CAN frame the emulated bus carries costs
``timebase.wire.can_frame_s`` once, however many emulated nodes hear it, and each
transaction the link's ``latency_s`` once; the exact advance for known transfers made by
canopen's own client (RemoteNode) on python-can's ``virtual`` bus.
Clauses: fakes/canopen/CANOPEN.md."""
from __future__ import annotations

import itertools
import struct
import threading

import canopen
import pytest

from fakes.canopen import DRIVE_EDS, ENCODER_EDS, CanopenRig
from fakes.sim import SimulatedBench
from timebase.wire import can_frame_s
from canclient import FrameRecorder

_ch = itertools.count()


class Master(FrameRecorder):
    def __init__(self, channel: str):
        super().__init__(channel)
        self.nodes = {n: self.net.add_node(n, str(DRIVE_EDS if n < 10 else ENCODER_EDS))
                      for n in (1, 2, 11, 12)}
        for node in self.nodes.values():
            node.sdo.RESPONSE_TIMEOUT = 0.5


@pytest.fixture
def make(plant):
    opened = []

    def _make(**link):
        channel = f"contract-canopen-wire-{next(_ch)}"
        rig = CanopenRig(plant, channel=channel, drives={"ns": 1, "ew": 2},
                         encoders={"ns": 11, "ew": 12}, **link)
        opened.append(rig)
        m = Master(channel)
        opened.append(m.net)
        return rig, m

    yield _make
    for thing in reversed(opened):
        thing.disconnect() if isinstance(thing, canopen.Network) else thing.close()


def test_an_expedited_upload_costs_its_two_frames_once_on_a_shared_bus(make, plant):
    rig, m = make()
    clock = plant.clock
    assert rig.network.frames_charged == 4     # the four boot-up messages
    t0 = clock.now()
    value = m.nodes[1].sdo.upload(0x1000, 0)
    request = bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])
    response = bytes([0x43, 0x00, 0x10, 0x00]) + value
    assert m.frames[0x581] == [response]
    expected = can_frame_s(0x601, request, 1_000_000) + can_frame_s(0x581, response, 1_000_000)
    assert clock.now() - t0 == pytest.approx(expected, abs=1e-12)
    assert 200e-6 < expected < 260e-6          # two 8-byte frames at 1 Mbit/s, with stuffing
    assert rig.network.frames_charged == 4 + 2  # four nodes on the bus, each frame once


def test_latency_once_per_request_and_the_bitrate(make, plant):
    rig, m = make(bitrate=250_000, latency_s=0.002)
    clock = plant.clock
    t0 = clock.now()
    value = m.nodes[11].sdo.upload(0x6004, 0)
    request = bytes([0x40, 0x04, 0x60, 0x00, 0, 0, 0, 0])
    response = bytes([0x43, 0x04, 0x60, 0x00]) + value
    expected = can_frame_s(0x60B, request, 250_000) + can_frame_s(0x58B, response, 250_000) + 0.002
    assert clock.now() - t0 == pytest.approx(expected, abs=1e-12)
    # a segmented upload: every request (initiate, each segment) is a round trip of its own
    t0 = clock.now()
    name = m.nodes[2].sdo.upload(0x1008, 0)
    replies = m.frames[0x582]
    requests = [bytes([0x40, 0x08, 0x10, 0x00, 0, 0, 0, 0])]
    requests += [bytes([0x60 | (0x10 * (k % 2)), 0, 0, 0, 0, 0, 0, 0]) for k in range(len(replies) - 1)]
    assert len(replies) == 1 + -(-len(name) // 7)
    expected = (sum(can_frame_s(0x602, r, 250_000) for r in requests)
                + sum(can_frame_s(0x582, r, 250_000) for r in replies) + 0.002 * len(requests))
    assert clock.now() - t0 == pytest.approx(expected, abs=1e-12)


def test_a_sync_and_the_tpdos_it_triggers_are_one_transaction(make, plant):
    rig, m = make(latency_s=0.001)
    clock = plant.clock
    m.net.nmt.state = "OPERATIONAL"           # broadcast: every node
    for _ in range(200):
        if all(s.nmt_state == "OPERATIONAL" for s in rig.slaves.values()):
            break
        plant.clock.sleep(0)
        threading.Event().wait(0.005)
    t0 = clock.now()
    m.net.sync.transmit()
    cobs = (0x181, 0x182, 0x18B, 0x18C)
    for cob in cobs:
        assert m.wait(cob, 1)
    pdos = [m.frames[cob][0] for cob in cobs]
    assert [len(p) for p in pdos] == [6, 6, 4, 4]
    expected = (can_frame_s(0x080, b"", 1_000_000) + 0.001
                + sum(can_frame_s(cob, p, 1_000_000) for cob, p in zip(cobs, pdos)))
    assert clock.now() - t0 == pytest.approx(expected, abs=1e-12)


def test_nmt_costs_latency_and_a_heartbeat_only_its_frame(make, plant):
    rig, m = make(latency_s=0.003)
    clock = plant.clock
    m.nodes[1].sdo.download(0x1017, 0, struct.pack("<H", 50))
    t0, n0 = clock.now(), rig.network.frames_charged
    m.net.send_message(0x000, bytes([0x80, 0x02]))     # NMT enter pre-operational, node 2
    for _ in range(200):
        if rig.network.frames_charged > n0:
            break
        threading.Event().wait(0.005)
    assert clock.now() - t0 == pytest.approx(can_frame_s(0, b"\x80\x02", 1_000_000) + 0.003,
                                             abs=1e-12)
    t1 = rig[1]._hb_next - 0.050
    clock.sleep(t1 + 0.050 - clock.now())          # exactly to the heartbeat's due time
    t_due = clock.now()
    assert m.wait(0x701, 1) == [b"\x7f"]
    assert clock.now() - t_due == pytest.approx(can_frame_s(0x701, b"\x7f", 1_000_000), abs=1e-12)


def test_the_simulated_bench_reads_bitrate_and_latency_from_the_devices():
    devices = [{"role": r, "protocol": "canopen", "bitrate": 500_000, "latency_s": 0.004}
               for r in ("axis.ns", "encoder.ns")]
    with SimulatedBench(devices) as bench:
        eps = bench.endpoints
        assert {ep["bitrate"] for ep in eps} == {500_000}
        net = canopen.Network()
        net.connect(interface="virtual", channel=eps[0]["address"])
        try:
            node = net.add_node(1, str(DRIVE_EDS))
            node.sdo.RESPONSE_TIMEOUT = 0.5
            t0 = bench.clock.now()
            value = node.sdo.upload(0x1000, 0)
            expected = (can_frame_s(0x601, bytes([0x40, 0, 0x10, 0, 0, 0, 0, 0]), 500_000)
                        + can_frame_s(0x581, bytes([0x43, 0, 0x10, 0]) + value, 500_000) + 0.004)
            assert bench.clock.now() - t0 == pytest.approx(expected, abs=1e-12)
        finally:
            net.disconnect()
    mixed = [dict(devices[0]), {**devices[1], "bitrate": 250_000}]
    with pytest.raises(ValueError, match="one bus: give one bitrate") as info:
        SimulatedBench(mixed).start()
    assert "\n" not in str(info.value) and "encoder.ns: 250000" in str(info.value)
    with pytest.raises(ValueError, match="latency_s"):
        SimulatedBench([{**devices[0], "latency_s": -1}]).start()


def _enabled_drives(m, rig, plant, nodes=(1, 2)):
    """Both drives OPERATIONAL and OPERATION ENABLED in profile position mode, over SDO from
    canopen's own client, each with a target in 0x607A (RPDO1 maps the controlword alone)."""
    m.net.nmt.state = "OPERATIONAL"
    for _ in range(200):
        if all(rig[n].nmt_state == "OPERATIONAL" for n in nodes):
            break
        threading.Event().wait(0.005)
    for n in nodes:
        sdo = m.nodes[n].sdo
        sdo.download(0x6060, 0, struct.pack("<b", 1))
        for cw in (0x06, 0x07, 0x0F):
            sdo.download(0x6040, 0, struct.pack("<H", cw))
        sdo.download(0x607A, 0, struct.pack("<i", 5_000 * n))
        assert rig[n].state == "OPERATION ENABLED"


def _applied(rig, nodes, cw=0x3F):
    for _ in range(400):
        if all(rig[n].cw_log[-1:] == [cw] for n in nodes):
            return True
        threading.Event().wait(0.005)
    return False


def _move_start(plant, role):
    return plant.axes[role]._plan[0].t0       # the plant's profile: when the move began


@pytest.mark.parametrize("handled", ["late", "early"])
def test_an_rpdo_acts_when_it_has_reached_its_node_however_late_the_rig_handles_it(make, plant, handled):
    """An RPDO has no answer: the rig does not move the clock for it; it is sent at the
    rig-clock time it carries, after latency_s, behind the frame before it (latency once for
    frames sent back to back), and the drive acts when its wire time has passed, whether the
    rig's thread gets to it after the clock has moved on (late) or before (early)."""
    import can

    rig, m = make(latency_s=0.001)
    clock = plant.clock
    _enabled_drives(m, rig, plant)
    tx = can.Bus(interface="virtual", channel=m.net.bus.channel_id,
                 preserve_timestamps=True)
    try:
        data = struct.pack("<H", 0x3F)           # new set-point, immediately, enabled
        t0 = clock.now()
        if handled == "late":
            plant.lock.acquire()                 # the rig's thread waits at the plant
        try:
            for cob in (0x201, 0x202):
                tx.send(can.Message(timestamp=t0, arbitration_id=cob, data=data, is_extended_id=False))
            if handled == "late":
                clock.sleep(0.05)                # the master's clock moves on meanwhile
        finally:
            if handled == "late":
                plant.lock.release()
        assert _applied(rig, (1, 2))
        w1, w2 = (can_frame_s(cob, data, 1_000_000) for cob in (0x201, 0x202))
        assert _move_start(plant, "ns") == pytest.approx(t0 + 0.001 + w1, abs=1e-12)
        assert _move_start(plant, "ew") == pytest.approx(t0 + 0.001 + w1 + w2, abs=1e-12)
        assert clock.now() - t0 == (0.05 if handled == "late" else 0.0)   # not charged
        # a request right behind them waits until they are off the wire
        t1 = clock.now()
        value = m.nodes[1].sdo.upload(0x1000, 0)
        req, resp = bytes([0x40, 0, 0x10, 0, 0, 0, 0, 0]), bytes([0x43, 0, 0x10, 0]) + value
        end = max(t1 + 0.001, t0 + 0.001 + w1 + w2) + can_frame_s(0x601, req, 1_000_000) \
            + can_frame_s(0x581, resp, 1_000_000)
        assert clock.now() == pytest.approx(end, abs=1e-12)
    finally:
        tx.shutdown()


def test_an_rpdo_stamped_off_the_rigs_clock_is_taken_as_sent_when_received(make, plant):
    """python-can's virtual bus stamps a frame with the wall clock unless told to keep the
    sender's stamp: a time the rig's clock has not reached is no send time on it, and the
    frame is taken as sent when the rig receives it (the clock standing still here)."""
    rig, m = make()
    clock = plant.clock
    _enabled_drives(m, rig, plant, nodes=(1,))
    t0 = clock.now()
    m.net.send_message(0x201, struct.pack("<H", 0x3F))   # stamped time.time() on the way
    assert _applied(rig, (1,))
    w = can_frame_s(0x201, struct.pack("<H", 0x3F), 1_000_000)
    assert _move_start(plant, "ns") == pytest.approx(t0 + w, abs=1e-12)
    assert clock.now() == t0
