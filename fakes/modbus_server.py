"""A Modbus slave emulator on pymodbus's own SERVER side, whose datastore is the plant.

Several units on one server (unit id -> device model + plant axis role(s), see
:mod:`fakes.modbus_maps`), over Modbus TCP on 127.0.0.1 or Modbus RTU on a PTY. The async
pymodbus server runs in its own thread with its own event loop; ``start()`` returns the
address a client connects to (``tcp://127.0.0.1:PORT`` or the PTY slave path) and
``close()`` stops it, leaving no thread, socket or fd behind.

Faults (one :class:`~fakes.faults.FaultInjector` per unit, ``emulator.faults[unit]``,
decided once per request when the request PDU arrives) act where a real device would:
  latency     the datastore answers ``latency_s`` late (real time)
  no_answer   the request is swallowed (no response at all)
  garble      1-3 bits of the response frame flipped on the wire. On RTU anywhere (the CRC
              then fails); on TCP in the MBAP header / function code only, since TCP has no
              Modbus checksum and flipped data bits would be undetectable by any client
  bad_crc     (RTU only) the response's CRC is inverted
  exception   the device answers with exception code ``exception_code``; nothing executes
  disconnect  the connection is closed (TCP socket; on RTU the PTY master, for good) and, on
              TCP, new connections are refused until ``restore()``
  stall       (drives) ``plant.axes[role].inject_stall()`` before the answer; the status
              word then shows the drive's fault bit
"""
from __future__ import annotations

import asyncio
import gc
import os
import threading
import tty
from functools import partial

from pymodbus.constants import ExcCodes
from pymodbus.datastore import ModbusBaseDeviceContext, ModbusServerContext
from pymodbus.framer import FramerType
from pymodbus.server import ModbusSerialServer, ModbusTcpServer
from pymodbus.server.requesthandler import ServerRequestHandler
from pymodbus.transport.serialtransport import SerialTransport

from fakes.faults import FaultInjector
from fakes.modbus_maps import MODELS

TCP_FAULTS = ("latency", "no_answer", "garble", "exception", "disconnect", "stall")
RTU_FAULTS = TCP_FAULTS + ("bad_crc",)
HOST = "127.0.0.1"


class PlantDeviceContext(ModbusBaseDeviceContext):
    """pymodbus device context of one unit: every read and write goes to the device model
    (and so to the plant) live; the unit's pending fault decision is applied here."""

    def __init__(self, emulator: "ModbusEmulator", unit: int, model):
        self.emu = emulator
        self.unit = unit
        self.model = model
        self._echo: list = []

    def reset(self):
        """Nothing to reset: the state is the plant's."""

    async def _fault(self, decision):
        if decision and "latency" in decision:
            await asyncio.sleep(decision.latency_s)
        if decision and "exception" in decision:
            return ExcCodes(decision.exception_code)
        return None

    async def async_getValues(self, func_code, address, count=1):
        if func_code in (5, 6):          # echo of a single write, after async_setValues
            return self._echo
        exc = await self._fault(self.emu._pending.get(self.unit))
        if exc is not None:
            return exc
        m = self.model
        result = {1: m.read_coils, 3: m.read_registers, 4: m.read_input_registers}.get(
            func_code, lambda a, c: 1)(address, count)
        return ExcCodes(result) if isinstance(result, int) else result

    async def async_setValues(self, func_code, address, values):
        exc = await self._fault(self.emu._pending.get(self.unit))
        if exc is not None:
            return exc
        m = self.model
        if func_code in (5, 15):
            if func_code == 15:
                return ExcCodes.ILLEGAL_FUNCTION
            rc = m.write_coil(address, bool(values[0]))
        elif func_code in (6, 16):
            rc = m.write_registers(address, [int(v) for v in values], func_code == 6)
        else:
            rc = 1
        self._echo = list(values)
        return ExcCodes(rc) if rc else None


class _Handler(ServerRequestHandler):
    """Per-connection request handler with the emulator's wire-level fault hooks."""

    def __init__(self, owner, emulator: "ModbusEmulator"):
        super().__init__(owner, None, None, None)
        self.emu = emulator
        self.trace_pdu = self._on_pdu
        self.trace_packet = self._on_packet

    def callback_connected(self) -> None:
        super().callback_connected()
        if self.emu.refusing or self.emu.stopping:
            # close the transport itself: close() is a no-op if it ran before connection_made
            self.transport.close()

    def _on_pdu(self, sending: bool, pdu):
        if sending:
            return pdu
        unit = pdu.dev_id
        inj = self.emu.faults.get(unit)
        if inj is None:
            return pdu
        model = self.emu.models.get(unit)
        allowed = self.emu.allowed if (model and model.is_drive) else tuple(
            k for k in self.emu.allowed if k != "stall")
        decision = inj.decide(allowed)
        self.emu._pending[unit] = decision
        if not decision:
            return pdu
        if "stall" in decision:
            assert model is not None        # "stall" is allowed only for a drive's model
            for role in model.roles:
                self.emu.plant.axes[role].inject_stall()
        if "disconnect" in decision:
            self.emu._disconnect(self)
            return None
        if "no_answer" in decision:
            return None
        return pdu

    def _on_packet(self, sending: bool, data: bytes) -> bytes:
        if not sending or len(data) < 4:
            return data
        unit = data[0] if self.emu.transport == "rtu" else data[6]
        decision = self.emu._pending.pop(unit, None)
        if not decision:
            return data
        inj = self.emu.faults[unit]
        if "bad_crc" in decision and self.emu.transport == "rtu":
            data = data[:-2] + bytes(b ^ 0xFF for b in data[-2:])
        if "garble" in decision:
            if self.emu.transport == "rtu":
                data = inj.garble(data)
            else:
                data = inj.garble(data[:8]) + data[8:]
        return data


class _TcpServer(ModbusTcpServer):
    def __init__(self, emulator, *args, **kwargs):
        self.emu = emulator
        super().__init__(*args, **kwargs)

    def callback_new_connection(self):
        return _Handler(self, self.emu)


class _RtuServer(ModbusSerialServer):
    def __init__(self, emulator, *args, **kwargs):
        self.emu = emulator
        super().__init__(*args, **kwargs)

    def callback_new_connection(self):
        return _Handler(self, self.emu)


class _MasterPort:
    """The PTY master fd with the few pyserial methods pymodbus's SerialTransport uses."""

    timeout = 0
    write_timeout = 0
    in_waiting = 0

    def __init__(self, fd: int):
        self.fd = fd

    def fileno(self) -> int:
        return self.fd

    def read(self, n: int) -> bytes:
        try:
            return os.read(self.fd, n)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:   # EIO: no slave side open right now
            return b""

    def write(self, data: bytes) -> int:
        return os.write(self.fd, data)   # BlockingIOError is handled by SerialTransport

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


class _PtyTransport(SerialTransport):
    """pymodbus's serial transport on an already open PTY master (no serial_for_url)."""

    def __init__(self, loop, protocol, port: _MasterPort):  # pylint: disable=super-init-not-called
        asyncio.Transport.__init__(self)
        self.async_loop = loop
        self.intern_protocol = protocol
        # pymodbus declares sync_serial a serial.Serial; the PTY master has what it calls
        self.sync_serial = port  # type: ignore[assignment]
        self.intern_write_buffer = []
        self.poll_task = None
        self._poll_wait_time = 0.0005


async def _create_pty_connection(loop, protocol_factory, port):
    protocol = protocol_factory()
    transport = _PtyTransport(loop, protocol, port)
    loop.call_soon(transport.setup)
    return transport, protocol


class ModbusEmulator:
    """Modbus slaves on one pymodbus server. ``units`` maps unit id -> (model, role or roles).

    Models: ``leadshine-cs2rs``, ``arcus-titan`` (drives, one role), ``briter-multiturn``
    (encoder, one role), ``dual-encoder`` (two roles). ``transport`` is "tcp" (``port`` 0 =
    any free port on 127.0.0.1) or "rtu" (a new PTY; ``baudrate`` is nominal, PTYs ignore it).
    """

    def __init__(self, plant, units: dict, *, transport: str = "tcp", port: int = 0,
                 baudrate: int = 115200, faults: dict | None = None, seed: int = 0):
        if transport not in ("tcp", "rtu"):
            raise ValueError(f"modbus emulator: transport must be 'tcp' or 'rtu', got {transport!r}")
        if not units:
            raise ValueError("modbus emulator: no units")
        self.plant = plant
        self.transport = transport
        self.port = port
        self.baudrate = baudrate
        self.allowed = RTU_FAULTS if transport == "rtu" else TCP_FAULTS
        self.models = {}
        for unit, spec in units.items():
            if not 1 <= int(unit) <= 247:
                raise ValueError(f"modbus emulator: unit id {unit} not in 1..247")
            model, roles = spec
            if model not in MODELS:
                raise ValueError(f"modbus emulator: unknown model {model!r}; known: "
                                 f"{', '.join(sorted(MODELS))}")
            roles = (roles,) if isinstance(roles, str) else tuple(roles)
            self.models[int(unit)] = MODELS[model](plant, roles, int(unit))
        self.faults: dict[int, FaultInjector] = {
            u: (faults or {}).get(u) or FaultInjector(device=f"modbus unit {u}", seed=seed + u)
            for u in self.models}
        self.refusing = False
        self.stopping = False
        self.address: str | None = None
        self._pending: dict = {}
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._master: _MasterPort | None = None
        self._slave_fd = -1
        self._server: _TcpServer | _RtuServer | None = None

    # -- life cycle ---------------------------------------------------------------------------
    def start(self) -> str:
        """Start serving; returns ``tcp://127.0.0.1:PORT`` or the PTY slave path."""
        if self._thread is not None:
            raise RuntimeError("modbus emulator already started")
        if self.transport == "rtu":
            master, slave = os.openpty()
            tty.setraw(slave)
            os.set_blocking(master, False)
            self._master, self._slave_fd = _MasterPort(master), slave
        self._thread = threading.Thread(target=self._run, name=f"modbus-fake-{self.transport}",
                                        daemon=True)
        self._thread.start()
        if not self._ready.wait(10.0) or self._error is not None:
            err = self._error
            self.close()
            raise RuntimeError(f"modbus emulator did not start: {err}")
        assert self.address is not None     # _main sets it before it sets _ready
        return self.address

    def close(self) -> None:
        """Stop the server and its thread; close every socket and PTY fd."""
        if self._thread is not None:
            if self._loop is not None and self._stop is not None and not self._loop.is_closed():
                try:
                    self._loop.call_soon_threadsafe(self._stop.set)
                except RuntimeError:
                    pass
            self._thread.join(10.0)
            self._thread = None
        if self._master is not None:
            self._master.close()
            self._master = None
        if self._slave_fd >= 0:
            os.close(self._slave_fd)
            self._slave_fd = -1

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close()

    def restore(self) -> None:
        """Accept connections again after a TCP ``disconnect`` fault."""
        self.refusing = False

    # -- the server thread ----------------------------------------------------------------------
    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        except BaseException as exc:  # noqa: BLE001 - reported to start()
            self._error = exc
            self._ready.set()
        finally:
            pending = [t for t in asyncio.all_tasks(loop) if not t.done()]
            for t in pending:
                t.cancel()
            if pending:
                loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
            for _ in range(3):   # callbacks those cancellations scheduled (transports closing)
                loop.run_until_complete(asyncio.sleep(0))
            # A connection accepted in the listener's last moments may still have a transport
            # whose protocol never saw connection_made: close whatever the loop still holds.
            leftover = list(getattr(loop, "_transports", {}).values())
            for transport in leftover:
                if transport is not None and not transport.is_closing():
                    transport.close()
            if leftover:
                loop.run_until_complete(asyncio.sleep(0))
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.close()
            # A client that connects and closes at once can leave an accepted socket in a
            # transport whose protocol never saw connection_made (observed on 3.11): only
            # its finaliser closes it, so collect it now rather than leak the fd.
            gc.collect()

    async def _main(self) -> None:
        self._stop = asyncio.Event()
        context = ModbusServerContext(
            devices={u: PlantDeviceContext(self, u, m) for u, m in self.models.items()},
            single=False)
        server: _TcpServer | _RtuServer
        if self.transport == "tcp":
            server = _TcpServer(self, context, framer=FramerType.SOCKET,
                                address=(HOST, self.port))
        else:
            server = _RtuServer(self, context, framer=FramerType.RTU,
                                port=os.ttyname(self._slave_fd), baudrate=self.baudrate)
            server.call_create = partial(_create_pty_connection, server.loop,
                                         server.handle_new_connection, self._master)
        self._server = server
        await server.serve_forever(background=True)
        if self.transport == "tcp":
            # a listening pymodbus server's transport is the asyncio.Server (typed BaseTransport)
            port = server.transport.sockets[0].getsockname()[1]  # type: ignore[attr-defined]
            self.address = f"tcp://{HOST}:{port}"
        else:
            self.address = os.ttyname(self._slave_fd)
        self._ready.set()
        await self._stop.wait()
        self.stopping = True
        await server.shutdown()
        # A connection accepted just before the listener closed is set up by a task that may
        # run after shutdown(): give those tasks a few turns and close what they opened, then
        # let closed transports run their connection_lost callbacks.
        for _ in range(4):
            await asyncio.sleep(0.002)
            for handler in list(server.active_connections.values()):
                handler.close()

    def _disconnect(self, handler) -> None:
        if self.transport == "tcp":
            self.refusing = True
        handler.close()
