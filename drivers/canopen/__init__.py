"""CANopen drivers, one module per profile: a CiA 402 drive in profile position mode and a
CiA 406 absolute encoder.

Written against CiA 301 (SDO, PDO, SYNC, NMT, EMCY), CiA 402-2 (device control state machine,
profile position mode 0x6060 = 1, homing mode 0x6060 = 6) and CiA 406 (position value 0x6004),
through the ``canopen`` library on any python-can interface. Real devices these are for:
Trinamic TMCM-1140/1160 (CANopen firmware), Faulhaber MC 5010, any CiA 402 stepper or servo
drive; CiA 406 encoders such as Kübler Sendix, Hengstler AC58, POSITAL IXARC.

Devices on one CAN bus share one :class:`CanLink` (one ``canopen.Network``, one python-can
bus, one Notifier thread), found by (interface, channel). On opening a node the driver:
checks the device type 0x1000 (profile 402 or 406), sends NMT PRE-OPERATIONAL, maps TPDO1
over SDO (drive: statusword 0x6041 + position actual value 0x6064, 48 bits; encoder: position
value 0x6004, 32 bits; transmission type 1 = on every SYNC) and disables TPDO2..4, sends NMT
OPERATIONAL and checks that one SYNC brings the PDO back. ``link.axis_statuses(axes)`` and
``link.read_encoders(encoders)`` cost one SYNC and the PDOs it triggers, for all nodes at once.
A drive with ``feedback = "sync"`` also gets RPDO1 mapped (target position 0x607A, then the
controlword 0x6040; event-driven): a move is its set-point in one frame (after the first, a
frame with bit 4 low before it). ``link.move_axes(axes, targets)`` sends every drive's
set-point RPDO and returns when the last has left the wire on the driver's clock; an RPDO has
no answer, so the next status shows each set-point acknowledged (statusword bit 12): one not
acknowledged by an enabled drive is sent again (class ``verify``), a refused one (internal
limit) is the axis's fault. Every frame sent carries its send time on the driver's clock
(``can.Message.timestamp``; on the ``virtual`` interface the bus keeps it,
``preserve_timestamps``), which a simulated rig's emulator acts on.

Configuration (SDO, confirmed) and commands (SDO writes of the controlword) are confirmed
exchanges; every object written holds an absolute value, so repeating a write whose
confirmation was lost is safe, and uploads are always safe to repeat: both are retried
``retries`` times. A SYNC cycle whose PDOs do not all arrive is repeated the same way.
NMT is unconfirmed and never retried (the SYNC check confirms it).

Errors: SDO abort → DeviceFault with the abort code; no answer → DeviceTimeout; a malformed
answer → ProtocolError; EMCY or Fault state → DeviceFault with the error code; the bus gone
→ DeviceDisconnected. Each names the device, node and object index:subindex. Frames with
identifiers nobody asked for, and PDOs of the wrong length, are ignored and counted in
``link.stats``. Waiting for frames is real time (frames move in real time); waiting for
the device between polls goes through the driver's clock.

Object dictionary: the RemoteNode's OD comes from ``cfg["eds"]`` when a lab gives its
device's EDS, else from the ones shipped in ``devicedata/eds/`` (one copy, which the fakes
read too). The driver addresses every object by index with explicit encoding, so any EDS of a
CiA 402 / 406 device will do.

Modules: :mod:`drivers.canopen.link` (CiA 301 on one bus: the network, SYNC, PDOs, the trace
hook), :mod:`drivers.canopen.node` (what every node shares: SDO with typed errors, NMT, TPDO1
mapping, EMCY), :mod:`drivers.canopen.cia402` (the drive and its state machine,
:class:`~drivers.canopen.cia402.State402`), :mod:`drivers.canopen.cia406` (the encoder).
"""
from drivers.canopen.cia402 import Cia402Axis, State402  # noqa: F401
from drivers.canopen.cia406 import Cia406Encoder  # noqa: F401
from drivers.canopen.link import CanLink  # noqa: F401
