"""A Zaber ASCII-protocol device (one or more daisy-chained X-MCB controllers) on a PTY,
written from Zaber's documents and judged by Zaber's own client, zaber-motion; it shares no
code with the driver. :mod:`fakes.zaber.emulator` frames, charges wire time, sends alerts
and injects faults; :mod:`fakes.zaber.device` executes the commands.

Wire format served here::

    /[device] [axis] [id] command [data...][:CC]\\n      (any of \\r, \\n, \\r\\n ends a command)
    @dd a [id] OK|RJ BUSY|IDLE FLAG data[:CC]\\r\\n      (reply)
    !dd a IDLE FLAG[:CC]\\r\\n                           (alert, when comm.alert is 1)

Sources
-------
[M7]  Zaber *ASCII Protocol Manual*, firmware 7 (zaber.com/protocol-manual?protocol=ASCII):
      "Message Format", "Reply Flags", "Warning Flags", "Physical Units", "Command
      Reference", "Setting Reference". No copy of it is stored here: clauses resting on it
      alone are marked (M7 only) and were checked against nothing else.
[ART] Zaber, "Zaber's ASCII Protocol" (zaber.com/articles/ascii-protocol, 2022): the reply's
      fields, info (#) and alert (!) messages, alerts disabled by default.
[W6]  Zaber wiki, "ASCII" (zaber.com/wiki/ASCII, the A-series protocol specification): the
      receiver's rules (header, footer, backspace, delete, supported characters), replies
      end in CR LF, no echo.
[ZM]  zaber-motion 10.3.0 (PyPI): what it sends (recorded by tests/contract/
      test_zaber_motion.py; its core library holds the strings ``get version``, ``get
      version.build``, ``get system.serial``, ``get system.axiscount``, ``get deviceid``,
      ``get comm.packet.size.max``, ``set comm.alert 1``, ``move min``, ``move vel``,
      ``encoder.pos``; identifying a 7.38 device it asks ``get peripheralid`` of each axis,
      not ``peripheral.id``, which its core also names) and its rejection texts: BADCOMMAND
      "The command or setting was incorrect or invalid", BADMESSAGEID "the ID was not either
      -- or a number from 0 to 99".
[AZM] freudenthal/ArduinoZaberMaster (GitHub, ZaberMaster.cpp), a public driver: its start-up
      sends ``warnings clear``, ``get system.axiscount`` and ``set comm.alert 1``.
[T]   timebase/wire.py (8N1 serial: 10 bits a byte; a link's latency once per transaction).

Clause table (clause: what the fake does | source | test)
---------------------------------------------------------
Framing
F1  A command starts at ``/`` and ends at CR, LF or both; replies end in CR LF; nothing is
    echoed | W6, M7 "Message Format" | test_zaber_fake.py (every test)
F2  Bytes before the first ``/`` are not a command; a later ``/`` is a character of it;
    backspace erases a byte; DEL or a byte outside 32..126 discards the command | W6 |
    test_zaber_strict::test_backspace_edits_and_a_control_character_discards_the_command
F3  ``/dev axis id``: device 0 (or none) is every device, each answering; axis 0 (or none)
    the whole device | M7 "Message Format", ART | test_daisy_chain_broadcast_answers_once_per_device
F4  Message id 0..99 echoed as two digits; above 99: RJ BADMESSAGEID, no id in the reply |
    M7, ZM | test_message_id_is_echoed, test_rejections_name_the_reason
F5  ``:CC`` = two's complement of the byte sum; a reply carries it when the command did or
    comm.checksum is 1 (the first rule: the fake's) | M7 "Checksums" (M7 only) |
    test_checksummed_command_gets_checksummed_reply
F6  A wrong checksum: the command is dropped, no reply (the fake's choice; a device was not
    checked) | none | test_wrong_checksum_is_dropped_without_reply
Replies and flags
R1  Reply fields: address, axis, [id], OK|RJ, BUSY|IDLE, the highest flag (``--`` none),
    data (0 when none) | ART, M7 | test_zaber_fake.py
R2  Flags by priority FF FD FQ FS FT FE FB WL WV WT WR NC NI NU; FS stalled (latched),
    FE limit, FD driver disabled, WR not homed, NI a motion interrupted (by stop, estop,
    home or another move; cleared by ``warnings clear``) | M7 "Warning Flags" (M7 only) |
    test_fresh_device_reports_driver_disabled_then_no_reference, test_stop_sets_interrupted_notice...
R3  Rejections: BADCOMMAND (unknown command or setting), BADDATA, BADAXIS, DEVICEONLY,
    DRIVERDISABLED, BADMESSAGEID, AGAIN | M7 "Reply Flags", ZM | test_rejections_name_the_reason
Device identity (what zaber-motion reads when it connects)
D1  deviceid by product: 1 axis X-MCB1 30221, 2 axes X-MCB2 30222 (UNVERIFIED ids: Zaber's
    device database could not be read here); other axis counts are refused at construction
    | ZM (it asks), M7 | test_identity_settings_agree_with_one_another,
    test_a_chain_of_single_axis_drives_reports_its_own_product_and_serials
D2  version 7.38 (a firmware-7 release), version.build 18347 (the fake's) | ZM, M7 | same
D3  system.serial 120000 + address: unique on a chain | ZM | same
D4  system.axiscount: the device's axes | ZM, AZM | same
D5  comm.packet.size.max 80 (lines are not checked against it: see "left") | ZM | same
D6  Device settings asked of an axis (deviceid, version, version.build, system.serial,
    system.axiscount, comm.checksum, comm.alert, comm.packet.size.max): RJ DEVICEONLY |
    M7 | test_identity_settings_agree_with_one_another
Settings (axis scope: axis 0 answers one value per axis)
S1  pos (microsteps), resolution 64, limit.min / limit.max (the plant's soft limits),
    peripheralid 0 (the name zaber-motion asks a 7.38 device for) | M7 "Setting Reference",
    ZM | test_get_several_settings_in_one_request, test_identity_settings_agree_...
S2  encoder.pos: where the rotor is, in microsteps, zeroed with the counter (power-on, home):
    a lost step shows as pos minus encoder.pos | M7, ZM (it reads it) |
    test_encoder_pos_follows_the_rotor_and_shows_lost_steps
S3  maxspeed = microsteps/s x 1.6384, accel = microsteps/s^2 x 1.6384 / 10000; set: 1..
    resolution x 16384 (maxspeed), >= 1 (accel), else BADDATA | M7 "Physical Units" |
    test_set_maxspeed_changes_the_plant_profile, test_bad_velocity_and_limit_moves_are_rejected
S4  comm.checksum, comm.alert: device settings, 0 or 1 (else BADDATA) | M7, ZM, AZM |
    test_comm_alert_is_a_device_setting_of_0_or_1
Commands
C1  move abs|rel N: a target outside limit.min..limit.max is BADDATA; data is checked
    before the driver's state (DRIVERDISABLED) | M7 "move" | test_rejections_name_the_reason
C2  move min | move max: to limit.min / limit.max at maxspeed | M7, ZM (move_min/move_max)
    | test_move_max_and_min_go_to_the_travel_limits; contract test_move_max_and_min_...
C3  move vel V (velocity data): runs at V until stopped or at the travel limit, maxspeed
    untouched; |V| > resolution x 16384 BADDATA; move vel 0 comes to rest | M7, ZM
    (move_velocity) | test_move_vel_runs_at_that_velocity_until_stopped,
    test_move_vel_stops_at_the_travel_limit, test_move_vel_0_comes_to_rest
C4  stop (decelerate), estop, home, driver enable|disable, warnings [clear] ("NN F1 F2"),
    the empty command (status) | M7, ART, ZM (polls with the empty command) |
    test_zaber_fake.py, contract test_detect_home_move_velocity_stop_and_read
C5  get S1 S2 ...: several settings in one reply | M7 | test_get_several_settings_in_one_request
C6  move abs|rel N V [A]: that move at velocity V (data, 1..resolution x 16384) and
    acceleration A (data, >= 1; without it, accel), maxspeed and accel untouched; re-targets
    a moving axis from its current velocity; V or A out of range (0 included) BADDATA |
    ZM (move_absolute / move_relative with velocity, acceleration: "Requires at least
    Firmware 7.25"; it sends ``move abs N V`` and ``move abs N V A``, with V the maxspeed
    it read when only A is given, never 0) |
    test_zaber_speed.py, contract test_move_absolute_at_a_velocity_cruises_at_it
Alerts
A1  comm.alert 0 at power-on: no alerts | ART, M7 | test_alerts_are_off_until_comm_alert_is_set
A2  With comm.alert 1, ``!dd a IDLE FLAG`` for each axis whose motion (move, home, stop's
    deceleration) has ended, unprompted, and before the reply to any later request |
    M7 "Alerts", ART, ZM (enable_alerts: ``/0 0 set comm.alert 1``, its alert events) |
    test_alert_when_a_move_ends_comes_before_the_next_reply,
    test_alert_is_sent_unprompted_once_the_motion_ends, contract test_alerts_enabled_by_...
A3  An alert carries a checksum when comm.checksum is 1 (the fake's reading of M7) |
    M7 (M7 only) | test_alert_carries_the_flag_and_a_checksum_when_comm_checksum_is_on
A4  Alerts only for motions that end after comm.alert was set | M7 (M7 only) | same tests
Wire time (the plant's clock)
W1  Each line received costs serial_s(len + 1 terminator byte, baudrate) before the device
    acts on it; each reply and alert serial_s(len, baudrate) before it is sent | T |
    test_zaber_wire::test_one_transaction_costs_request_latency_and_reply_exactly,
    test_the_device_acts_after_the_request_has_crossed_the_wire, test_an_alert_costs_...
W2  The link's latency_s once per answered request (with its first reply); none for a
    request no device answers | T | test_a_request_for_another_device_costs_...,
    test_a_broadcast_answered_twice_costs_one_latency_and_both_replies
W3  baudrate / latency_s from the rig's device params (defaults 115200 and 0, the driver's);
    one port, one value | T, drivers/params.py | test_the_simulated_bench_takes_baudrate_...
Declined (answered as a device without them answers)
N1  Any other command or setting, e.g. what zaber-motion's identification also asks
    (device.hw.modified, comm.command.packets.max, comm.word.size.max, get.settings.max),
    peripheral.id, set pos, tools, io, trigger, stream, lockstep: RJ BADCOMMAND | M7, ZM |
    test_settings_the_fake_does_not_have_are_rejected_badcommand
Left lenient or unverified (see the reports of issue 11)
L1  A line longer than comm.packet.size.max is accepted; message id ``--`` is BADCOMMAND;
    any number of settings in one ``get`` (get.settings.max unknown); a move commanded while
    FS/FE is latched answers OK and does not move (M7's rule not at hand).

Fault injection: one :class:`~fakes.faults.FaultInjector` per emulated device, asked once
per request addressed to it (:data:`FAULT_KINDS`).
"""
from fakes.zaber.device import (ACCEL_DATA_PER_USTEP_S2, FLAG_PRIORITY, INT32,
                                VELOCITY_DATA_PER_USTEP_S)
from fakes.zaber.emulator import FAULT_KINDS, ZaberEmulator, lrc

__all__ = ["ACCEL_DATA_PER_USTEP_S2", "FAULT_KINDS", "FLAG_PRIORITY", "INT32",
           "VELOCITY_DATA_PER_USTEP_S", "ZaberEmulator", "lrc"]
