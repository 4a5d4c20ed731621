"""The simulated bench: one plant, the emulators a rig asks for, reached with the raw protocol
libraries (pymodbus client, pyserial, canopen RemoteNode), and nothing left behind."""
import math
import os
import struct
from pathlib import Path

import can
import canopen
import pytest
import serial
from pymodbus.client import ModbusTcpClient

from bench.run.rig import sim_devices
from bench.scene.config import load_rig
from fakes.plant import Plant
from fakes.sim import SimulatedBench

RIGS = Path(__file__).resolve().parents[2] / "rigs"
# the devices of the bench's one default rig (bench/scene/default_rig.toml)
DEFAULT_DEVICES = sim_devices(load_rig(None))
ARCSEC = math.pi / 648000


def int32(hi, lo):
    v = (hi << 16) | lo
    return v - (1 << 32) if v >= 1 << 31 else v


def serial_ask(port: str, line: bytes) -> bytes:
    with serial.serial_for_url(port, baudrate=115200, timeout=2.0) as s:
        s.write(line)
        return s.read_until(b"\n" if line.startswith(b"/") else b"\r")


def test_default_bench_endpoints_share_one_modbus_server():
    with SimulatedBench(DEFAULT_DEVICES, seed=4) as sim:
        eps = sim.endpoints
        assert [e["role"] for e in eps] == [d["role"] for d in DEFAULT_DEVICES]
        assert [e["protocol"] for e in eps] == ["modbus-tcp"] * 4 + ["elcomat"]
        assert len({e["address"] for e in eps[:4]}) == 1
        assert eps[0]["address"].startswith("tcp://127.0.0.1:")
        assert [e["unit"] for e in eps[:4]] == [1, 2, 3, 4]
        assert [e["model"] for e in eps[:4]] == ["leadshine-cs2rs"] * 2 + ["briter-multiturn"] * 2
        assert eps[4]["address"].startswith("/dev/pts/") and os.path.exists(eps[4]["address"])
        assert isinstance(sim.plant, Plant) and sim.plant.clock is sim.clock
        assert sim.faults["axis.ns"].device == "modbus unit 1"
        assert sim.faults["enc_ew"] is sim.faults["encoder.ew"]


def test_modbus_encoder_registers_are_the_plant_encoder():
    with SimulatedBench(DEFAULT_DEVICES, seed=4) as sim:
        ax = sim.plant.axes["ew"]
        ax.enable()
        ax.move_to(-25_000)
        while ax.moving:
            sim.clock.sleep(0.01)
        sim.clock.sleep(2.0)
        ep = sim.endpoints[3]
        client = ModbusTcpClient(ep["host"], port=ep["tcp_port"], timeout=2)
        try:
            assert client.connect()
            rr = client.read_holding_registers(0, count=2, device_id=4)
            assert not rr.isError()
            counts = int32(*rr.registers)
        finally:
            client.close()
        expected = ax.encoder_angle() * ax.config.encoder_counts_per_rad
        assert abs(counts - expected) < 8
        assert counts < -100_000        # the move shows: -25 000 steps ≈ -0.12 rad


def test_elcomat_endpoint_measures_the_truth():
    with SimulatedBench([{"role": "truth", "protocol": "elcomat"}], seed=9) as sim:
        reply = serial_ask(sim.endpoints[0]["address"], b"a\r").decode()
        kind, status, x, y = reply.split()
        ew, ns = sim.plant.truth(noise=False)
        assert (kind, status) == ("4", "003")
        assert float(x) == pytest.approx(ew / ARCSEC, abs=0.2)   # 0.2 µrad RMS noise = 0.04"
        assert float(y) == pytest.approx(ns / ARCSEC, abs=0.2)


def test_from_rig_serial_rig_daisy_chain_and_rtu():
    rig = load_rig(RIGS / "sim-serial.toml")
    with SimulatedBench.from_rig(rig) as sim:
        eps = {e["role"]: e for e in sim.endpoints}
        assert eps["axis.ns"]["protocol"] == "zaber-ascii"
        assert eps["axis.ns"]["address"] == eps["axis.ew"]["address"]   # one chain, one PTY
        assert (eps["axis.ns"]["device_number"], eps["axis.ew"]["device_number"]) == (1, 2)
        assert eps["encoder.ns"]["protocol"] == "modbus-rtu"
        assert eps["encoder.ns"]["address"].startswith("/dev/pts/")
        assert eps["encoder.ns"]["address"] == eps["encoder.ew"]["address"]
        assert sim.plant.seed == 2 and sim.faults["axis.ns"] is not sim.faults["axis.ew"]
        reply = serial_ask(eps["axis.ew"]["address"], b"/2 1 driver enable\n")
        assert reply.startswith(b"@02 1 OK")
        reply = serial_ask(eps["axis.ew"]["address"], b"/2 1 move abs 1000\n")
        assert reply.startswith(b"@02 1 OK BUSY")
        assert sim.plant.axes["ew"].target == 1000 and sim.plant.axes["ns"].target == 0


def test_from_rig_carries_the_mechanics_into_the_plant(tmp_path):
    text = (RIGS / "sim-can.toml").read_text()
    text = text.replace("steps_per_rev = 12800\ngear_ratio = 100\nsoft_limits_deg = [-15.0, 15.0]\nhome_deg = 0.0",
                        "steps_per_rev = 51200\ngear_ratio = 25\nsoft_limits_deg = [-15.0, 15.0]\nhome_deg = 0.5", 1)
    text = text.replace("counts_per_rev = 16777216", "counts_per_rev = 1048576", 1)
    path = tmp_path / "rig.toml"
    path.write_text(text)
    rig = load_rig(path)
    sim = SimulatedBench.from_rig(rig)
    try:
        ns = sim.plant.axes["ns"]
        assert (ns.config.steps_per_rev, ns.config.gear_ratio) == (51200, 25)
        assert ns.config.encoder_counts_per_rev == 2 ** 20
        assert sim.plant.axes["ew"].config.encoder_counts_per_rev == 2 ** 24
        # the rig's home angle is where the plant's home switch sits (plus its hidden error)
        assert abs(sim.plant.hidden.ns_zero - math.radians(0.5)) < 60e-6
        assert abs(sim.plant.hidden.ew_zero) < 60e-6
    finally:
        sim.close()


def test_canopen_nodes_share_one_virtual_bus_and_answer_sdo():
    devices = [{"role": "axis.ns", "protocol": "canopen", "node_id": 1},
               {"role": "encoder.ns", "protocol": "canopen", "node_id": 3}]
    with SimulatedBench(devices, seed=1) as sim:
        eps = sim.endpoints
        assert eps[0]["address"] == eps[1]["address"] and eps[0]["interface"] == "virtual"
        net = canopen.Network()
        net.connect(interface="virtual", channel=eps[0]["address"])
        try:
            enc = canopen.RemoteNode(3, canopen.objectdictionary.ObjectDictionary())
            net.add_node(enc)
            raw = enc.sdo.upload(0x6004, 0)
            drive = canopen.RemoteNode(1, canopen.objectdictionary.ObjectDictionary())
            net.add_node(drive)
            status = struct.unpack("<H", drive.sdo.upload(0x6041, 0))[0]
        finally:
            net.disconnect()
        value = struct.unpack("<I", raw)[0]
        expected = sim.plant.axes["ns"].encoder_angle() * sim.plant.axes["ns"].config.encoder_counts_per_rad
        diff = (value - expected + 2 ** 31) % 2 ** 32 - 2 ** 31
        assert abs(diff) < 8
        assert status & 0x4F == 0x40            # CiA 402: switch on disabled after power-on


def test_canopen_over_slcan_pty_pair():
    devices = [{"role": "encoder.ew", "protocol": "canopen", "node_id": 12}]
    with SimulatedBench(devices, seed=1, can_transport="slcan") as sim:
        ep = sim.endpoints[0]
        assert ep["interface"] == "slcan" and ep["address"].startswith("/dev/pts/")
        bus = can.Bus(interface="slcan", channel=ep["address"], sleep_after_open=0)
        net = canopen.Network(bus)
        net.connect()
        try:
            node = canopen.RemoteNode(12, canopen.objectdictionary.ObjectDictionary())
            net.add_node(node)
            node.sdo.RESPONSE_TIMEOUT = 2.0
            raw = node.sdo.upload(0x6004, 0)
        finally:
            net.disconnect()
        assert len(raw) == 4


def test_faults_of_every_role_on_a_shared_device_reach_its_injector():
    zaber = [{"role": "axis.ns", "protocol": "zaber-ascii"}, {"role": "axis.ew", "protocol": "zaber-ascii"}]
    with SimulatedBench(zaber, faults={"axis.ew": {"no_answer": 0.5}}) as sim:   # one 2-axis device
        assert sim.faults["axis.ns"] is sim.faults["axis.ew"]
        assert sim.faults["axis.ew"].rates == {"no_answer": 0.5}
    dual = [{"role": "encoder.ns", "protocol": "modbus-tcp", "unit": 5, "model": "dual-encoder"},
            {"role": "encoder.ew", "protocol": "modbus-tcp", "unit": 5, "model": "dual-encoder"}]
    with SimulatedBench(dual, faults={"encoder.ew": {"garble": 0.1}}) as sim:
        assert sim.faults["encoder.ns"].rates == {"garble": 0.1}
    bench = SimulatedBench(dual, faults={"encoder.ns": {"garble": 0.1}, "encoder.ew": {"garble": 0.2}})
    with pytest.raises(ValueError, match=r"encoder.ns, encoder.ew share one emulated device "
                                         r"\(modbus unit 5\): give one garble rate, not 0.1 and 0.2"):
        bench.start()
    assert bench.endpoints == []


def test_faults_from_the_rig_reach_the_emulators():
    with SimulatedBench(DEFAULT_DEVICES, seed=2, faults={"encoder.ns": {"no_answer": 1.0}, "truth": {"garble": 0.25}}) as sim:
        assert sim.faults["encoder.ns"].rates == {"no_answer": 1.0}
        assert sim.faults["truth"].rates == {"garble": 0.25}
        assert sim.faults["axis.ns"].rates == {}
        ep = sim.endpoints[2]
        client = ModbusTcpClient(ep["host"], port=ep["tcp_port"], timeout=0.3, retries=0)
        try:
            client.connect()
            rr = client.read_holding_registers(0, count=2, device_id=1)   # unit 1 answers
            assert not rr.isError()
        finally:
            client.close()
        assert sim.faults["encoder.ns"].injected == 0
        sim.faults["axis.ns"].arm("exception")
        client = ModbusTcpClient(ep["host"], port=ep["tcp_port"], timeout=0.3, retries=0)
        try:
            client.connect()
            rr = client.read_holding_registers(0x1003, count=1, device_id=1)
            assert rr.isError() and rr.exception_code == 4
        finally:
            client.close()


@pytest.mark.parametrize("devices,message", [
    ([{"role": "axis.up", "protocol": "zaber-ascii"}], "unknown device role 'axis.up'"),
    ([{"role": "axis.ns", "protocol": "rs232"}], "unknown protocol 'rs232'"),
    ([{"role": "truth", "protocol": "modbus-tcp", "unit": 1}], "protocol modbus-tcp cannot play a truth"),
    ([{"role": "axis.ns", "protocol": "zaber-ascii"}, {"role": "axis_ns", "protocol": "canopen"}],
     "role axis.ns given twice"),
    ([{"protocol": "canopen"}], "needs key 'role'"),
])
def test_bad_device_lists_are_refused(devices, message):
    with pytest.raises(ValueError, match=message):
        SimulatedBench(devices)


@pytest.mark.parametrize("devices,message", [
    ([{"role": "axis.ns", "protocol": "modbus-tcp", "unit": 1},
      {"role": "axis.ew", "protocol": "modbus-tcp", "unit": 1}], "Modbus unit 1 given twice"),
    ([{"role": "encoder.ns", "protocol": "modbus-rtu", "unit": 0}], "unit id must be 1..247"),
    ([{"role": "axis.ns", "protocol": "modbus-tcp", "unit": 1, "model": "acme-9000"}],
     "no emulated Modbus device 'acme-9000'"),
    ([{"role": "axis.ns", "protocol": "zaber-ascii", "device": 1, "axis": 2}], "axes must be 1..N"),
    ([{"role": "axis.ns", "protocol": "canopen", "node_id": 5},
      {"role": "encoder.ns", "protocol": "canopen", "node_id": 5}], "node id 5 given twice"),
])
def test_bad_endpoints_fail_at_start_and_leave_nothing_running(devices, message):
    sim = SimulatedBench([{"role": "truth", "protocol": "elcomat"}] + devices)
    with pytest.raises(ValueError, match=message):
        sim.start()
    sim.close()   # already closed by the failed start; a second close is harmless


def test_faults_for_absent_devices_are_refused():
    with pytest.raises(ValueError, match="faults given for devices the rig does not have: axis.ew"):
        SimulatedBench([{"role": "truth", "protocol": "elcomat"}], faults={"axis_ew": {"stall": 0.1}})


def test_dual_encoder_interface_reads_both_axes_on_one_unit():
    devices = [{"role": "encoder.ns", "protocol": "modbus-tcp", "unit": 5, "model": "dual-encoder"},
               {"role": "encoder.ew", "protocol": "modbus-tcp", "unit": 5, "model": "dual-encoder"}]
    with SimulatedBench(devices, seed=3) as sim:
        ns, ew = sim.plant.axes["ns"], sim.plant.axes["ew"]
        ew.enable()
        ew.move_to(9_000)
        while ew.moving:
            sim.clock.sleep(0.01)
        ep = sim.endpoints[0]
        client = ModbusTcpClient(ep["host"], port=ep["tcp_port"], timeout=2)
        try:
            client.connect()
            regs = client.read_holding_registers(0, count=4, device_id=5).registers
        finally:
            client.close()
        cpr = ns.config.encoder_counts_per_rad
        assert abs(int32(*regs[:2]) - ns.encoder_angle() * cpr) < 8
        assert abs(int32(*regs[2:]) - ew.encoder_angle() * cpr) < 8


def test_real_clock_option_and_close_twice():
    sim = SimulatedBench([{"role": "truth", "protocol": "elcomat"}], clock="real")
    sim.start()
    t0 = sim.clock.now()
    sim.clock.sleep(0.01)
    assert sim.clock.now() - t0 >= 0.01
    sim.close()
    sim.close()
    with pytest.raises(ValueError, match=r"clock must be 'sim', 'real' or an object with now\(\) and sleep\(\)"):
        SimulatedBench([], clock="fast")
