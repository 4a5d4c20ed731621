"""CANopen slaves of the simulated rig, one module per profile: CiA 402 stepper drives and
CiA 406 encoders.

Each slave is a :class:`canopen.LocalNode` built from an EDS of ``devicedata/eds/`` (the one
copy, shared with the drivers) and answers on a python-can bus the way a device maker's
firmware would, written from the CiA documents (not from any driver):

* CiA 301: SDO server (strict, see below), NMT slave (boot-up, PRE-OPERATIONAL, OPERATIONAL,
  STOPPED, reset), SYNC consumer: every TPDO with transmission type 1..240 is sent on every
  n-th SYNC while OPERATIONAL (a LocalNode never sends TPDOs by itself, so the slave builds
  each mapped PDO from its object dictionary and calls ``transmit()``), event-driven RPDOs
  (types 254/255 apply at once, 0..240 at the next SYNC), EMCY producer. PDO mappings can be
  rewritten over SDO; mapping entries are checked (mappable object, at most 64 bits).
* CiA 402-2 (drive): the state machine (Switch on disabled, Ready to switch on, Switched on,
  Operation enabled, Quick stop active, Fault reaction active, Fault) driven by the
  controlword 0x6040 and reported in the statusword 0x6041; profile position mode (0x6060 = 1:
  target 0x607A, new set-point bit 4 with set-point acknowledge in statusword bit 12, change
  set immediately bit 5, relative bit 6, halt bit 8, target reached bit 10, internal limit
  bit 11) and homing mode (0x6060 = 6: start bit 4, homing attained bit 12). Profile velocity
  and acceleration 0x6081/0x6083 (limited to 0x607F) are taken with each set-point, a
  buffered one included: its cruise speed and acceleration on the plant (CANOPEN.md).
  Faults of the plant axis ("stall" → 0x8611 following error, "limit" → 0x8612) take the
  drive to Fault with an EMCY; fault reset is the rising edge of controlword bit 7.
* CiA 406 (encoder): position value 0x6004 from ``plant.axes[role].encoder_counts()``, with
  code sequence (0x6000 bit 0), scaling (bit 2, 0x6001 measuring units per revolution),
  preset 0x6003 and the total measuring range 0x6002 (0 = 2**32).

Fault injection: one :class:`fakes.faults.FaultInjector` per node, asked once per SDO
request and once per SYNC: latency (answer late, real time), no_answer (SDO request
ignored), drop (the SDO response or the TPDO is not sent), garble (SDO response with an
invalid command specifier; on SYNC a frame with an identifier nobody uses plus the TPDO
truncated by one byte), emcy (EMCY with ``emcy_code``; a drive goes to Fault), disconnect
(the node falls silent for good: bus-off), stall (``inject_stall`` on the plant axis).

Transports: any ``can.BusABC`` (``bus=``) or ``interface``/``channel``. In tests python-can's
``virtual`` interface; across processes :class:`SlcanPtyBridge` joins two PTYs so both sides
can open python-can's ``slcan`` interface on a path (nothing leaves the machine).

Object access is as strict as a device's (:mod:`fakes.canopen.sdo`: canopen's LocalNode
answers sub-indices that do not exist and checks no limits); heartbeats (0x1017) and
event-timer TPDOs (0x1800+n sub 5) are produced on the rig's clock; every frame charges its
wire time on that clock (:mod:`fakes.canopen.bus`). The clause table, each clause with its
source and test: ``fakes/canopen/CANOPEN.md``.

Modules: :mod:`fakes.canopen.node` (CiA 301: what every slave does), :mod:`fakes.canopen.sdo`
(the strict object access and SDO server), :mod:`fakes.canopen.bus` (wire time, the producer
thread), :mod:`fakes.canopen.cia402` (the drive and its state machine),
:mod:`fakes.canopen.cia406` (the encoder), :mod:`fakes.canopen.rig` (every slave of the rig
on one bus; the slcan PTY bridge).
"""
from fakes.canopen.cia402 import Cia402Slave, State402  # noqa: F401
from fakes.canopen.cia406 import Cia406Slave  # noqa: F401
from fakes.canopen.node import DRIVE_EDS, ENCODER_EDS, SDO_FAULTS, SYNC_FAULTS  # noqa: F401
from fakes.canopen.rig import CanopenRig, SlcanPtyBridge  # noqa: F401
