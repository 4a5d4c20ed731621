"""What each of the engine's transactions costs on the rig's buses, in seconds: the wire time
of its frames at the link's baud or bit rate (:mod:`timebase.wire`, the figures the fakes
charge and the drivers count) plus the link's ``latency_s`` param once per transaction
(default 0; a Modbus TCP link's default is :data:`timebase.wire.TCP_LATENCY_S`).

The transactions are the ones the engine makes (:mod:`bench.run.motion`) through the drivers'
batched paths (:mod:`drivers.base`): per move leg, each axis's move command (CANopen: the
set-point RPDOs of both drives, back to back, which have no answer) and one status poll
once the profile should have ended; per settle, the encoder reads (one batch per sample);
per frame, one truth reading (after a dwell, begun by the ELCOMAT's split reading while the
encoders are read, each on its own line: :meth:`BusCost.paired_read`). Frames are sized as the drivers write them and the devices answer:

* Modbus RTU: FC03/04 read 8 bytes out, 5 + 2n back; FC06 8/8; FC16 9 + 2n out, 8 back;
  FC05 8/8; each frame after its t3.5 (:func:`timebase.wire.rtu_frame_s`). Modbus TCP: the
  latency alone (100 Mbit Ethernet's wire time is negligible beside it).
* Zaber ASCII (8N1): ``/d a id command:CC\\n`` out, ``@0d a id OK BUSY -- data:CC\\r\\n`` back
  (message ids cycle through 0..99: 1.9 digits on average); a status poll of one axis on each
  of several devices is one ``get pos`` to address 0, answered by each device.
* ELCOMAT (8N1): ``a\\r\\n`` out, ``4 003 <x> <y>\\r`` back (arc seconds, ``%.3f``).
* CANopen: an RPDO1 of 6 bytes per set-point edge; a SYNC (no data) and the TPDO1 of every
  node on the bus it triggers (drive: statusword + position, encoder: position), each
  frame with its actual stuff bits (:func:`timebase.wire.can_frame_s`).
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

from timebase import wire

MSG_ID_DIGITS = 1.9          # Zaber message ids 0..99 written without padding: mean length
ARCSEC = math.pi / (180 * 3600)


def _p(dev, key, default):
    v = getattr(dev, "params", {}).get(key, default)
    return default if v is None else v


def _profile_of(dev):
    """The Modbus profile ``dev`` names, parsed once per file version (drivers.modbus.profile's
    cache by path, mtime and size, the one the rig's check fills at load), not once per
    transaction costed."""
    from drivers.modbus.profile import cached_profile

    return cached_profile(_p(dev, "profile", ""))


def _rtu_s(out: float, back: float, baud: float) -> float:
    return wire.rtu_frame_s(out, baud) + wire.rtu_frame_s(back, baud)  # type: ignore[arg-type]


@dataclass(frozen=True)
class BusCost:
    """Seconds per transaction kind for one rig (see the module docstring)."""

    rig: Any            # a RigConfig, or any object with its axes, encoders, truth, bus

    # -- per link kind ----------------------------------------------------------------------
    def _modbus(self, dev, out: float, back: float) -> float:
        tcp = getattr(self.rig, "bus", "tcp") == "tcp" and getattr(self.rig, "simulated", False) \
            or str(_p(dev, "port", "")).startswith("tcp://")
        if tcp:
            return float(_p(dev, "latency_s", wire.TCP_LATENCY_S))
        baud = float(_p(dev, "baudrate", 115200))
        return _rtu_s(out, back, baud) + float(_p(dev, "latency_s", 0.0))

    def _zaber(self, dev, out: float, back: float) -> float:
        baud = float(_p(dev, "baudrate", 115200))
        return wire.serial_s(out + back, baud) + float(_p(dev, "latency_s", 0.0))  # type: ignore[arg-type]

    def _can(self, dev, frames: list[tuple[int, bytes]]) -> float:
        rate = float(_p(dev, "bitrate", 1_000_000))
        return sum(wire.can_frame_s(i, d, rate) for i, d in frames) + float(_p(dev, "latency_s", 0.0))

    # -- the engine's transactions ----------------------------------------------------------
    def move_commands(self, targets) -> list[float]:
        """Seconds of each axis's move command, in the engine's order (ns, ew); for CANopen
        one entry: the set-point RPDOs of both drives, sent back to back (the link's latency
        once: the driver's move returns when the last has left the wire)."""
        axes = [self.rig.axes[r] for r in ("ns", "ew")]
        if all(a.driver == "cia402" for a in axes):
            frames = [(0x200 + int(_p(a, "node_id", 1)), struct.pack("<iH", int(t), 0x3F))
                      for a, t in zip(axes, targets) for _ in range(2)]
            return [self._can(axes[0], frames)]
        out = []
        for a, t in zip(axes, targets):
            if a.driver == "zaber-ascii":
                out.append(self._zaber(a, self._zaber_move(a, t), len("@01 1 00 OK BUSY -- 0:CC\r\n")))
            elif a.driver == "modbus-drive":
                out.append(sum(self._modbus(a, o, b) for o, b in self._modbus_command(a, "move_to")))
            else:
                out.append(0.0)
        return out

    def move_starts(self, targets) -> tuple[float, float]:
        """When each drive (ns, ew) starts its profile, in seconds after the first move command
        begins: when it acts on the command (``move_commands`` counts until it is answered).
        Zaber: once the command line is in (the emulator charges the line, acts, then
        answers). Modbus: on the last request of its command, as for encoder reads
        (:meth:`encoder_sample_at`). CANopen: on receipt of its set-point RPDO (transmission
        type 255), the second of its two (bit 4 low, then high with the target:
        drivers/canopen/cia402.py ``_send_setpoint``), before the SYNC that confirms both."""
        axes = [self.rig.axes[r] for r in ("ns", "ew")]
        if all(a.driver == "cia402" for a in axes):
            rate = float(_p(axes[0], "bitrate", 1_000_000))
            lat = float(_p(axes[0], "latency_s", 0.0))
            rpdo = [wire.can_frame_s(0x200 + int(_p(a, "node_id", 1)), struct.pack("<iH", int(t), 0x3F), rate)
                    for a, t in zip(axes, targets) for _ in range(2)]
            # each drive's two RPDOs (bit 4 low, then high with the target), taken on receipt
            return (lat + sum(rpdo[:2]), lat + sum(rpdo[:4]))
        out, t = [], 0.0
        for a, tgt, cost in zip(axes, targets, self.move_commands(targets)):
            if a.driver == "zaber-ascii":
                out.append(t + wire.serial_s(self._zaber_move(a, tgt), float(_p(a, "baudrate", 115200))))  # type: ignore[arg-type]
            elif a.driver == "modbus-drive":
                frames = self._modbus_command(a, "move_to") or [(8, 8)]
                out.append(t + sum(self._modbus(a, o, b) for o, b in frames[:-1])
                           + self._modbus_acts(a, frames[-1][0]))
            else:
                out.append(t)
            t += cost
        return (out[0], out[1])

    def _zaber_move(self, a, target) -> float:
        return len(f"/{_p(a, 'device', 1)} {_p(a, 'axis', 1)}  move abs {int(target)}:CC\n") + MSG_ID_DIGITS

    def _tpdo_nodes(self) -> list[tuple[int, str | None, bytes]]:
        """(node id, the encoder's role or None for a drive, a TPDO1's data) of each CAN node."""
        nodes: list[tuple[int, str | None, bytes]] = []
        for role in ("ns", "ew"):
            a, e = self.rig.axes[role], self.rig.encoders[role]
            if a.driver == "cia402":
                nodes.append((int(_p(a, "node_id", 1)), None, struct.pack("<Hi", 0x1637, 0)))
            if e.driver == "cia406":
                nodes.append((int(_p(e, "node_id", 3)), role, struct.pack("<I", 0)))
        return nodes

    def _modbus_command(self, dev, name: str) -> list[tuple[int, int]]:
        prof = _profile_of(dev)
        frames = []
        for step in prof.commands.get(name, ()):
            if step.coil is not None:
                frames.append((8, 8))                      # FC05
            elif len(step.words) + step.words.count("target") == 1:
                frames.append((8, 8))                      # FC06
            else:
                n = len(step.words) + step.words.count("target")
                frames.append((9 + 2 * n, 8))              # FC16
        return frames

    def status_poll(self, targets) -> float:
        """Seconds of one status poll of both axes standing at ``targets``."""
        axes = [self.rig.axes[r] for r in ("ns", "ew")]
        kind = {a.driver for a in axes}
        if kind == {"cia402"}:
            return self.sync_s()
        if kind == {"zaber-ascii"}:
            devs = [int(_p(a, "device", 1)) for a in axes]
            nums = [int(_p(a, "axis", 1)) for a in axes]
            if len(set(devs)) == len(devs) and len(set(nums)) == 1:    # one get pos to address 0
                out = len(f"/0 {nums[0]}  get pos:CC\n") + MSG_ID_DIGITS
                back = sum(len(f"@01 1 00 OK IDLE -- {int(t)}:CC\r\n") for t in targets)
                return self._zaber(axes[0], out, back)
            if len(set(devs)) == 1:
                out = len(f"/{devs[0]} 0  get pos:CC\n") + MSG_ID_DIGITS
                back = len("@01 0 00 OK IDLE -- :CC\r\n" + " ".join(str(int(t)) for t in targets))
                return self._zaber(axes[0], out, back)
            return sum(self._zaber(a, len("/1 1  get pos:CC\n") + MSG_ID_DIGITS,
                                   len(f"@01 1 00 OK IDLE -- {int(t)}:CC\r\n")) for a, t in zip(axes, targets))
        total = 0.0
        for a in axes:          # Modbus: one read of each unit's position + status (mapped or spans)
            if a.driver != "modbus-drive":
                continue
            total += sum(self._modbus(a, 8, 5 + 2 * n) for n in self._modbus_reads(a, ("position", "status")))
        return total

    def _modbus_reads(self, dev, keys) -> list[int]:
        """Words of each read of one device's ``keys`` (its profile's read plan)."""
        from drivers.modbus.plan import plan_reads

        prof = _profile_of(dev)
        ch = int(_p(dev, "channel", 0))
        regs = [prof.register(k, ch) for k in keys]
        if prof.mapping is not None:
            return [sum(r.words for r in regs)]
        return [s.count for s in plan_reads(regs, prof)]

    def encoder_read(self) -> float:
        """Seconds of one read of both encoders (one batch)."""
        encs = [self.rig.encoders[r] for r in ("ns", "ew")]
        kind = {e.driver for e in encs}
        if kind == {"cia406"}:
            return self.sync_s()
        total = 0.0
        units: dict = {}
        for e in encs:
            if e.driver == "modbus-encoder":
                units.setdefault(int(_p(e, "unit", 0)), []).append(e)
        for devs in units.values():     # one read per unit (two channels of one unit: one FC03)
            from drivers.modbus.plan import plan_reads

            prof = _profile_of(devs[0])
            regs = [prof.register("position", int(_p(e, "channel", 0))) for e in devs]
            total += sum(self._modbus(devs[0], 8, 5 + 2 * s.count) for s in plan_reads(regs, prof))
        return total

    def encoder_sample_at(self) -> tuple[float, float]:
        """When each encoder (ns, ew) samples its position in one read of both, in seconds
        after the read begins: when the device acts on its request, after the transactions
        before it. Modbus: units in the engine's order (ns, ew; two channels of one unit: one
        read, one instant), each acting after its request frame on RTU (the emulator, like a
        device, answers what it read then) and half its link's latency into its transaction on
        TCP (the request's half of the round trip). CANopen: every node samples on receiving the
        SYNC, whatever its TPDO's place on the bus. Any other encoder: half way through the
        read."""
        encs = [self.rig.encoders[r] for r in ("ns", "ew")]
        kind = {e.driver for e in encs}
        if kind == {"cia406"}:
            return self._can_sample_at()
        if kind != {"modbus-encoder"}:
            half = 0.5 * self.encoder_read()
            return (half, half)
        from drivers.modbus.plan import plan_reads

        units: dict = {}
        for e in encs:
            units.setdefault(int(_p(e, "unit", 0)), []).append(e)
        at: dict = {}
        t = 0.0
        for unit, devs in units.items():
            prof = _profile_of(devs[0])
            regs = [prof.register("position", int(_p(e, "channel", 0))) for e in devs]
            for i, span in enumerate(plan_reads(regs, prof)):
                if i == 0:
                    at[unit] = t + self._modbus_acts(devs[0], 8)
                t += self._modbus(devs[0], 8, 5 + 2 * span.count)
        return (at[int(_p(encs[0], "unit", 0))], at[int(_p(encs[1], "unit", 0))])

    def _modbus_acts(self, dev, out: float) -> float:
        """Seconds into one Modbus transaction at which the device acts on the request."""
        tcp = getattr(self.rig, "bus", "tcp") == "tcp" and getattr(self.rig, "simulated", False) \
            or str(_p(dev, "port", "")).startswith("tcp://")
        if tcp:
            return 0.5 * float(_p(dev, "latency_s", wire.TCP_LATENCY_S))
        return wire.rtu_frame_s(out, float(_p(dev, "baudrate", 115200)))  # type: ignore[arg-type]

    def _can_sample_at(self) -> tuple[float, float]:
        """Every node latches its synchronous TPDO when the SYNC reaches it (CiA 301
        §7.2.2.2; fakes/canopen/CANOPEN.md): both encoders at the SYNC's receipt."""
        dev = self.rig.encoders["ns"]
        rate = float(_p(dev, "bitrate", 1_000_000))
        t = float(_p(dev, "latency_s", 0.0)) + wire.can_frame_s(0x080, b"", rate)
        return (t, t)

    def truth_read(self, ew: float, ns: float) -> float:
        """Seconds of one truth reading at the optical angles ``ew``, ``ns`` (rad)."""
        t = getattr(self.rig, "truth", None)
        if t is None or t.driver != "elcomat":
            return 0.0
        back = len(f"4 003 {ew / ARCSEC:.3f} {ns / ARCSEC:.3f}\r")
        baud = float(_p(t, "baudrate", 9600))
        return wire.serial_s(3 + back, baud) + float(_p(t, "latency_s", 0.0))

    def truth_start_at(self) -> float | None:
        """When the engine starts the truth sensor's split reading in a paired read of the
        encoders (bench.run.motion ``_read_paired``), in seconds after the read begins: when
        the E/W encoder samples (:meth:`encoder_sample_at`; on the full disk's short dwell the
        E/W axis rings most), so that the instrument, which measures as its command begins,
        sees the mirror then. None where the truth driver cannot split a reading (all but
        ``elcomat``) or the rig has no truth sensor."""
        t = getattr(self.rig, "truth", None)
        if t is None or t.driver != "elcomat":
            return None
        return self.encoder_sample_at()[1]

    def paired_read(self, ew: float, ns: float) -> float:
        """Seconds of a paired read (:meth:`truth_start_at`) at the optical angles ``ew``,
        ``ns`` (rad): the encoders' read and the truth reading side by side on their own
        lines, until the later ends; without a split, the one after the other."""
        at = self.truth_start_at()
        enc, truth = self.encoder_read(), self.truth_read(ew, ns)
        return enc + truth if at is None else max(enc, at + truth)

    def sync_s(self) -> float:
        """One SYNC and the TPDO1 of every node it triggers (all four of the rig's CAN nodes)."""
        frames: list[tuple[int, bytes]] = [(0x080, b"")]
        dev = None
        for role in ("ns", "ew"):
            a, e = self.rig.axes[role], self.rig.encoders[role]
            if a.driver == "cia402":
                dev = a
                frames.append((0x180 + int(_p(a, "node_id", 1)), struct.pack("<Hi", 0x1637, 0)))
            if e.driver == "cia406":
                dev = dev or e
                frames.append((0x180 + int(_p(e, "node_id", 3)), struct.pack("<I", 0)))
        return self._can(dev, frames) if dev is not None else 0.0
