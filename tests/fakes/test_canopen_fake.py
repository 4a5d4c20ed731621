"""The CANopen slaves driven by canopen's own client side: BaseNode402 walking the CiA 402
state machine and moving in profile position mode, raw SDO/NMT/SYNC/EMCY exchanges, the
CiA 406 encoder objects, and every injected fault as a protocol client sees it."""
from __future__ import annotations

import itertools
import struct

import can
import canopen
import pytest
from canopen.profiles.p402 import BaseNode402
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from fakes.canopen import DRIVE_EDS, ENCODER_EDS, CanopenRig, SlcanPtyBridge
from timebase.clock import SimClock
from fakes.faults import FaultInjector
from fakes.plant import Plant, PlantConfig
from canclient import FrameRecorder

_ch = itertools.count()


@pytest.fixture
def plant():
    p = Plant(PlantConfig(), clock=SimClock(), seed=3)
    yield p
    p.close()


class Client(FrameRecorder):
    """A raw canopen master on the rig's virtual channel, collecting frames by COB-ID."""

    def __init__(self, channel: str):
        super().__init__(channel)
        self.drive = self.net.add_node(1, str(DRIVE_EDS))
        self.encoder = self.net.add_node(11, str(ENCODER_EDS))
        for n in (self.drive, self.encoder):
            n.sdo.RESPONSE_TIMEOUT = 0.3

    wait_frames = FrameRecorder.wait

    def sync_cycle(self, cob: int) -> bytes:
        before = len(self.frames.get(cob, []))
        self.net.sync.transmit()
        got = self.wait_frames(cob, before + 1)
        assert len(got) == before + 1, f"no PDO 0x{cob:03X} after SYNC"
        return got[-1]

    def close(self):
        self.net.disconnect()


@pytest.fixture
def rig(plant):
    channel = f"fake-can-{next(_ch)}"
    faults = {1: FaultInjector("drive 1", seed=1), 11: FaultInjector("encoder 11", seed=2)}
    with CanopenRig(plant, channel=channel, drives={"ns": 1, "ew": 2}, encoders={"ns": 11},
                    faults=faults) as r:
        r.channel = channel
        yield r


@pytest.fixture
def client(rig):
    c = Client(rig.channel)
    yield c
    c.close()


def _advance_until(plant, pred, dt=0.01, n=500):
    for _ in range(n):
        if pred():
            return True
        plant.clock.sleep(dt)
    return pred()


def test_basenode402_walks_to_operation_enabled_and_moves(plant, rig):
    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.05
    node = BaseNode402(1, str(DRIVE_EDS))
    net.add_node(node)
    net.connect(interface="virtual", channel=rig.channel)
    try:
        node.sdo.RESPONSE_TIMEOUT = 0.5
        node.nmt.state = "PRE-OPERATIONAL"
        node.setup_402_state_machine(read_pdos=True)
        assert 0x6041 in node.tpdo_values and 0x6040 in node.rpdo_pointers  # from the EDS PDOs
        node.nmt.state = "OPERATIONAL"
        net.sync.start(0.005)
        node.state = "OPERATION ENABLED"
        assert node.state == "OPERATION ENABLED"
        assert rig.drives["ns"].state == "OPERATION ENABLED" and plant.axes["ns"].enabled
        node.op_mode = "PROFILED POSITION"
        assert node.op_mode == "PROFILED POSITION"
        node.sdo["Target position"].raw = 25_000
        node.controlword = 0x3F  # enable operation + new set-point + change immediately
        for _ in range(100):
            if node.check_statusword() & 0x1000:
                break
        assert node.statusword & 0x1000, "set-point acknowledge (bit 12) never came"
        node.controlword = 0x2F
        assert _advance_until(plant, lambda: node.check_statusword() & 0x400 and not plant.axes["ns"].moving)
        assert plant.axes["ns"].position == 25_000
        assert node.sdo["Position actual value"].raw == 25_000
        node.state = "SWITCH ON DISABLED"
        assert not plant.axes["ns"].enabled
    finally:
        net.sync.stop()
        net.disconnect()


def test_identity_and_sdo_aborts(client):
    d = client.drive.sdo
    assert d[0x1000].raw & 0xFFFF == 402
    assert client.encoder.sdo[0x1000].raw & 0xFFFF == 406
    assert d[0x1018][2].raw == 0x402
    d[0x6081].raw = 12_345
    assert d[0x6081].raw == 12_345
    cases = [(lambda: d.upload(0x2000, 0), 0x06020000),
             (lambda: d.download(0x6041, 0, b"\0\0"), 0x06010002),
             (lambda: d.download(0x6060, 0, b"\x03"), 0x06090030),           # velocity mode
             (lambda: d.download(0x6098, 0, b"\x63"), 0x06090030),           # homing method 99
             (lambda: d.download(0x6081, 0, b"\0\0\0\0"), 0x06090030),
             (lambda: d.download(0x1A01, 1, struct.pack("<I", 0x60980008)), 0x06040041),
             (lambda: d.download(0x1A00, 1, struct.pack("<I", 0x60640020)), 0x06010000),  # valid
             (lambda: d.upload(0x1018, 9), 0x06090011)]
    for call, code in cases:
        with pytest.raises(SdoAbortedError) as info:
            call()
        assert info.value.code == code


def test_pdo_mapping_length_is_checked(client):
    d = client.drive.sdo
    d.download(0x1A01, 0, b"\0")
    for k in range(1, 4):
        d.download(0x1A01, k, struct.pack("<I", 0x60640020))
    with pytest.raises(SdoAbortedError) as info:
        d.download(0x1A01, 0, b"\x03")  # 96 bits
    assert info.value.code == 0x06040042


def test_sync_sends_tpdos_only_when_operational(client, plant):
    cob = 0x181
    client.net.sync.transmit()
    assert client.wait_frames(cob, 1, timeout=0.2) == []  # PRE-OPERATIONAL: no PDOs
    client.drive.nmt.state = "OPERATIONAL"
    data = client.sync_cycle(cob)
    sw, pos = struct.unpack("<Hi", data)
    assert sw & 0x4F == 0x40 and pos == plant.axes["ns"].position  # switch on disabled
    client.encoder.nmt.state = "OPERATIONAL"
    (counts,) = struct.unpack("<I", client.sync_cycle(0x18B))
    n = 1 << 32
    assert abs(((counts - plant.axes["ns"].encoder_counts()) + n // 2) % n - n // 2) <= 10
    # transmission type 2: every second SYNC
    client.drive.nmt.state = "PRE-OPERATIONAL"
    client.drive.sdo.download(0x1800, 2, b"\x02")
    client.drive.nmt.state = "OPERATIONAL"
    before = len(client.frames.get(cob, []))
    for _ in range(4):
        client.net.sync.transmit()
        client.wait_frames(0x18B, len(client.frames.get(0x18B, [])) + 1)
    assert len(client.frames.get(cob, [])) - before == 2


def test_every_node_samples_its_synchronous_tpdos_at_the_sync_receipt(client, rig, plant):
    from timebase.wire import can_frame_s
    client.drive.nmt.state = "OPERATIONAL"
    client.encoder.nmt.state = "OPERATIONAL"
    plant.axes["ns"].enable()
    plant.axes["ns"].move_to(90_000)
    plant.clock.sleep(0.3)                      # cruising: the encoder moves ~0.4 counts a µs
    client.sync_cycle(0x18B)                    # the last frame of a cycle in: the bus is idle
    sampled: list[float] = []
    enc = rig.encoders["ns"]
    value = enc.position_value
    enc.position_value = lambda: (sampled.append(plant.clock.now()), value())[1]
    t0 = plant.clock.now()
    client.sync_cycle(0x18B)
    # the drive's TPDO goes out first, yet the encoder sampled when the SYNC had arrived
    # (sent at t0, its frame's wire time later), as the drive did
    at = t0 + can_frame_s(0x80, b"", 1_000_000)
    assert len(sampled) == 1 and sampled[0] == pytest.approx(at, abs=1e-9)
    assert rig.drives["ns"].sync_sampled_t == enc.sync_sampled_t == sampled[0]
    assert plant.clock.now() - at > 150e-6      # both TPDOs after it: arrival is no sampling time


def test_nmt_stopped_silences_sdo_and_reset_restores_defaults(client, rig):
    d = client.drive
    d.sdo[0x6081].raw = 777
    d.nmt.state = "STOPPED"
    with pytest.raises(SdoCommunicationError):
        d.sdo.upload(0x1000, 0)
    d.nmt.state = "RESET"
    boot = client.wait_frames(0x701, 1)
    assert boot and boot[-1] == b"\x00"
    assert rig[1].nmt_state == "PRE-OPERATIONAL"
    assert d.sdo[0x6081].raw == int(rig.plant.axes["ns"].config.max_speed)


def _enable(sdo):
    sdo[0x6060].raw = 1  # profile position (the EDS default is 0, no mode)
    for cw in (0x06, 0x07, 0x0F):
        sdo[0x6040].raw = cw
    return sdo[0x6041].raw


def test_state_machine_quick_stop_halt_and_fault_reset(client, rig, plant):
    sdo = client.drive.sdo
    assert sdo[0x6041].raw & 0x4F == 0x40
    sdo[0x6040].raw = 0x07  # switch on from switch on disabled is no transition
    assert sdo[0x6041].raw & 0x4F == 0x40
    assert _enable(sdo) & 0x6F == 0x27
    sdo[0x607A].raw = 50_000
    sdo[0x6040].raw = 0x3F
    assert sdo[0x6041].raw & 0x1000
    sdo[0x6040].raw = 0x2F
    assert not sdo[0x6041].raw & 0x1000
    plant.clock.sleep(0.3)
    sdo[0x6040].raw = 0x12F  # halt
    assert _advance_until(plant, lambda: sdo[0x6041].raw & 0x400)
    stopped = plant.axes["ns"].position
    assert 0 < stopped < 50_000
    sdo[0x6040].raw = 0x2F  # halt released: the positioning continues
    assert _advance_until(plant, lambda: sdo[0x6041].raw & 0x400 and not plant.axes["ns"].moving)
    assert plant.axes["ns"].position == 50_000
    # quick stop with option code 2: stop, then switch on disabled
    sdo[0x6040].raw = 0x0B
    assert _advance_until(plant, lambda: sdo[0x6041].raw & 0x4F == 0x40)
    # option code 6: stay in quick stop active, enable operation goes back (transition 16)
    sdo[0x605A].raw = 6
    _enable(sdo)
    sdo[0x6040].raw = 0x02
    assert sdo[0x6041].raw & 0x6F == 0x07
    sdo[0x6040].raw = 0x0F
    assert sdo[0x6041].raw & 0x6F == 0x27
    # a fault, then fault reset (rising edge of bit 7)
    rig[1].raise_emcy(0x5530)
    assert sdo[0x6041].raw & 0x4F == 0x08 and sdo[0x603F].raw == 0x5530
    assert sdo[0x1001].raw == 0x01 and not plant.axes["ns"].enabled
    sdo[0x6040].raw = 0x80
    assert sdo[0x6041].raw & 0x4F == 0x40 and sdo[0x603F].raw == 0


def test_software_limit_sets_internal_limit_bit(client, plant):
    sdo = client.drive.sdo
    lo, hi = sdo[0x607D][1].raw, sdo[0x607D][2].raw
    assert (lo, hi) == (plant.axes["ns"].config.soft_min_steps, plant.axes["ns"].config.soft_max_steps)
    _enable(sdo)
    sdo[0x607A].raw = hi + 1
    sdo[0x6040].raw = 0x3F
    sw = sdo[0x6041].raw
    assert sw & 0x0800 and sw & 0x1000 and sw & 0x0400
    assert not plant.axes["ns"].moving


def test_buffered_set_point_waits_for_the_current_move(client, plant):
    sdo = client.drive.sdo
    _enable(sdo)
    sdo[0x607A].raw = 20_000
    sdo[0x6040].raw = 0x1F   # single set-point, not immediate
    sdo[0x6040].raw = 0x0F
    sdo[0x607A].raw = -10_000
    sdo[0x6040].raw = 0x1F   # buffered: the first move goes on
    assert sdo[0x6041].raw & 0x1000
    assert plant.axes["ns"].target == 20_000
    # the slave acts when the bus asks: the buffered set-point starts at the first exchange
    assert _advance_until(plant, lambda: sdo[0x6041].raw and plant.axes["ns"].target == -10_000)
    sdo[0x6040].raw = 0x0F
    assert _advance_until(plant, lambda: sdo[0x6041].raw & 0x400 and not plant.axes["ns"].moving)
    assert plant.axes["ns"].position == -10_000


def test_homing_mode(client, plant):
    sdo = client.drive.sdo
    _enable(sdo)
    sdo[0x607A].raw = 30_000
    sdo[0x6040].raw = 0x3F
    sdo[0x6040].raw = 0x2F
    assert _advance_until(plant, lambda: not plant.axes["ns"].moving)
    sdo[0x6060].raw = 6
    assert sdo[0x6061].raw == 6
    sdo[0x6040].raw = 0x1F
    sw = sdo[0x6041].raw
    assert not sw & 0x400 and not sw & 0x1000  # in progress
    assert _advance_until(plant, lambda: sdo[0x6041].raw & 0x1400 == 0x1400, dt=0.05)
    assert sdo[0x6064].raw == 0 and plant.axes["ns"].homed


def test_rpdo_controlword_event_driven(client, rig):
    client.drive.nmt.state = "OPERATIONAL"
    for cw in (0x06, 0x07, 0x0F):
        client.net.send_message(0x201, struct.pack("<H", cw))
    client.wait_frames(0x181, 0, timeout=0.05)
    client.drive.sdo.upload(0x1000, 0)  # the RPDOs went before this request on one bus
    assert rig[1].cw_log[-3:] == [0x06, 0x07, 0x0F]
    assert rig[1].state == "OPERATION ENABLED"


def test_encoder_preset_direction_scaling_and_range(client, plant):
    sdo = client.encoder.sdo
    assert sdo[0x6501].raw == 1 << 24 and sdo[0x6002].raw == 0  # 0: the full UNSIGNED32 range
    counts = plant.axes["ns"].encoder_counts()
    assert abs(sdo[0x6004].raw - counts % (1 << 32)) <= 10
    sdo[0x6000].raw = 0x0001  # code sequence reversed
    assert abs(sdo[0x6004].raw - (-counts) % (1 << 32)) <= 10
    sdo[0x6000].raw = 0x0004  # scaling on: 4096 units per revolution
    sdo[0x6001].raw = 4096
    v = sdo[0x6004].raw
    assert abs(((v - counts * 4096 // (1 << 24)) + 2**31) % 2**32 - 2**31) <= 1
    sdo[0x6003].raw = 1000    # preset: the position value reads 1000 now
    assert abs(sdo[0x6004].raw - 1000) <= 1
    sdo[0x6002].raw = 1 << 12
    with pytest.raises(SdoAbortedError) as info:
        sdo[0x6003].raw = 1 << 12
    assert info.value.code == 0x06090030
    assert 0 <= sdo[0x6004].raw < 1 << 12


@pytest.mark.parametrize("kind", ["no_answer", "drop", "disconnect"])
def test_sdo_faults_seen_by_a_raw_client(client, rig, kind):
    rig[1].faults.arm(kind)
    with pytest.raises(SdoCommunicationError, match="No SDO response"):
        client.drive.sdo.upload(0x1000, 0)
    if kind == "disconnect":
        with pytest.raises(SdoCommunicationError):
            client.drive.sdo.upload(0x1000, 0)
    else:
        assert client.drive.sdo[0x1000].raw & 0xFFFF == 402
    assert [r.kind for r in rig[1].faults.log] == [kind]


def test_sdo_garble_and_latency(client, rig):
    rig[1].faults.arm("garble")
    with pytest.raises(SdoCommunicationError, match="Unexpected response"):
        client.drive.sdo.upload(0x1000, 0)
    rig[1].faults.latency_s = 0.05
    rig[1].faults.arm("latency")
    assert client.drive.sdo[0x1000].raw & 0xFFFF == 402  # late, but inside the 0.3 s timeout
    assert [r.kind for r in rig[1].faults.log] == ["garble", "latency"]   # it was injected


def test_emcy_and_stall_faults(client, rig, plant):
    sdo = client.drive.sdo
    _enable(sdo)
    rig[1].faults.emcy_code = 0x4310
    rig[1].faults.arm("emcy")
    assert sdo[0x6041].raw & 0x4F == 0x08
    (emcy,) = client.wait_frames(0x81, 1)
    code, reg = struct.unpack_from("<HB", emcy)
    assert (code, reg) == (0x4310, 0x01)
    sdo[0x6040].raw = 0x80
    assert client.wait_frames(0x81, 2)[-1][:2] == b"\0\0"  # EMCY error reset
    _enable(sdo)
    rig[1].faults.arm("stall")
    assert sdo[0x6041].raw & 0x4F == 0x08
    assert struct.unpack_from("<HB", client.wait_frames(0x81, 3)[-1]) == (0x8611, 0x21)
    assert plant.axes["ns"].fault == "stall"


def test_sync_faults_drop_garble_latency(client, rig):
    client.drive.nmt.state = "OPERATIONAL"
    client.sync_cycle(0x181)
    rig[1].faults.arm("drop")
    client.net.sync.transmit()
    assert len(client.wait_frames(0x181, 2, timeout=0.2)) == 1
    rig[1].faults.arm("garble")
    client.net.sync.transmit()
    bad = client.wait_frames(0x181, 2)
    assert len(bad[-1]) == 5 and len(client.wait_frames(0x7F0, 1)) == 1
    rig[1].faults.latency_s = 0.02
    rig[1].faults.arm("latency")
    assert len(client.sync_cycle(0x181)) == 6
    assert [r.kind for r in rig[1].faults.log] == ["drop", "garble", "latency"]


def test_slcan_over_a_pty_pair(plant):
    """Emulator and master each on python-can's slcan interface, joined by two PTYs."""
    with SlcanPtyBridge() as bridge:
        bus = can.Bus(interface="slcan", channel=bridge.a, sleep_after_open=0, bitrate=1_000_000)
        with CanopenRig(plant, bus=bus, drives={"ns": 1}, encoders={}) as rig:
            net = canopen.Network()
            net.NOTIFIER_CYCLE = 0.05
            node = net.add_node(1, str(DRIVE_EDS))
            net.connect(interface="slcan", channel=bridge.b, sleep_after_open=0, bitrate=1_000_000)
            try:
                node.sdo.RESPONSE_TIMEOUT = 1.0
                assert node.sdo[0x1000].raw & 0xFFFF == 402
                assert _enable(node.sdo) & 0x6F == 0x27
                assert rig.drives["ns"].state == "OPERATION ENABLED"
            finally:
                net.disconnect()
