"""One Modbus RTU line to one unit (``pymodbus`` 3.x), for the EPick driver.

Requests are serialized (the keep-alive poll and the caller share the line) and every failure
comes back as a typed error: no answer, a garbled answer, a broken link, a Modbus exception.
"""

from __future__ import annotations

import socket
import threading
from typing import Callable

from ihvs.drivers.errors import ConnectionLostError, CorruptFrameError, DeviceError, UnreachableError
from ihvs.drivers.sdk import require

# Modbus exception codes a gateway (such as a TCP-to-RS485 forwarder) uses for a silent unit.
GATEWAY_NO_ANSWER = {0x0A: "gateway path unavailable", 0x0B: "gateway target device failed to respond"}
MODBUS_EXCEPTIONS = {1: "illegal function", 2: "illegal data address", 3: "illegal data value", 4: "device failure"}


class ModbusRTULink:
    """RTU framing over a serial port (``transport: serial``) or over TCP (``transport: rtu_tcp``).

    ``config`` carries transport, device, baudrate, host, port, unit_id, timeout_s and retries.
    ``client_factory(config, trace_packet)`` may replace the pymodbus client construction.
    """

    def __init__(self, config, name: str, client_factory: Callable | None = None):
        self.config = config
        self.name = name
        self._client_factory = client_factory
        self._client = None
        self._exceptions = None
        self._lock = threading.Lock()
        self._rx_seen = False

    @property
    def where(self) -> str:
        c = self.config
        place = f"{c.host}:{c.port} (RTU over TCP)" if c.transport == "rtu_tcp" else f"{c.device} at {c.baudrate} baud"
        return f"unit {c.unit_id} on {place}"

    def hint(self) -> str:
        c = self.config
        if c.transport == "rtu_tcp":
            return f"is the UR controller at {c.host} on, and the RS-485 URCap installed, running and serving port {c.port}?"
        return f"is {c.device} the RS-485 adapter, and may this user open it (group dialout)?"

    def open(self) -> None:
        require("pymodbus", self.name, "pymodbus")
        import pymodbus.exceptions

        self._exceptions = pymodbus.exceptions
        client = (self._client_factory or make_client)(self.config, self._trace_packet)
        if not client.connect():
            client.close()
            raise UnreachableError(f"{self.name}: cannot open {self.where}: {self.hint()}", self.name)
        self._client = client

    def close(self) -> None:
        with self._lock:
            client, self._client = self._client, None
        if client is not None:
            client.close()

    def read_input_registers(self, what: str, address: int, count: int) -> list[int]:
        unit = self.config.unit_id
        response = self._exchange(what, lambda client: client.read_input_registers(address, count=count, device_id=unit))
        registers = list(response.registers)
        if len(registers) != count:
            raise CorruptFrameError(f"{self.name}: {what}: asked {self.where} for {count} registers, got {len(registers)}", self.name)
        return registers

    def write_registers(self, what: str, address: int, values: list[int]) -> None:
        unit = self.config.unit_id
        self._exchange(what, lambda client: client.write_registers(address, values, device_id=unit))

    def _trace_packet(self, sending: bool, data: bytes) -> bytes:
        # pymodbus hands every received chunk through here: bytes seen but no valid frame means a
        # garbled answer, no bytes at all means silence.
        if not sending and data:
            self._rx_seen = True
        return data

    def _exchange(self, what: str, request: Callable):
        errors, c = self._exceptions, self.config
        with self._lock:
            if self._client is None:
                raise ConnectionLostError(f"{self.name}: {what}: the link to {self.where} is closed", self.name)
            drain(self._client)
            self._rx_seen = False
            try:
                response = request(self._client)
            except errors.ConnectionException as exc:
                raise ConnectionLostError(f"{self.name}: {what}: the link to {self.where} broke ({exc}); {self.hint()}", self.name) from None
            except errors.ModbusIOException:
                attempts = c.retries + 1
                if self._rx_seen:
                    raise CorruptFrameError(
                        f"{self.name}: {what}: bytes came back from {self.where} but no valid answer (CRC or framing "
                        f"error) in {attempts} attempt(s): check the RS-485 wiring and termination and that baudrate "
                        f"{c.baudrate} matches the gripper",
                        self.name,
                    ) from None
                raise ConnectionLostError(
                    f"{self.name}: {what}: no answer from {self.where} within {c.timeout_s} s ({attempts} attempt(s))",
                    self.name,
                ) from None
            except errors.ModbusException as exc:
                raise ConnectionLostError(f"{self.name}: {what} on {self.where} failed: {exc}", self.name) from None
        if response.isError():
            code = getattr(response, "exception_code", 0)
            if code in GATEWAY_NO_ANSWER:
                raise ConnectionLostError(
                    f"{self.name}: {what}: the gateway at {self.where} reports {GATEWAY_NO_ANSWER[code]} "
                    f"(Modbus exception 0x{code:02X})",
                    self.name,
                )
            raise DeviceError(
                f"{self.name}: {what}: unit {c.unit_id} refused the request with Modbus exception 0x{code:02X} "
                f"({MODBUS_EXCEPTIONS.get(code, 'unknown exception')}): is unit {c.unit_id} really an EPick?",
                self.name,
            )
        return response


def make_client(config, trace_packet: Callable):
    from pymodbus import FramerType
    from pymodbus.client import ModbusSerialClient, ModbusTcpClient

    common = dict(timeout=config.timeout_s, retries=config.retries, trace_packet=trace_packet, reconnect_delay=0)
    if config.transport == "rtu_tcp":
        return ModbusTcpClient(config.host, port=config.port, framer=FramerType.RTU, **common)
    # 8N1 is the EPick's fixed framing; only the baud rate is configurable.
    return ModbusSerialClient(
        config.device, framer=FramerType.RTU, baudrate=config.baudrate, bytesize=8, parity="N", stopbits=1, **common
    )


def drain(client) -> None:
    """Drop bytes left on a TCP link by an answer that came too late, so that they are not taken
    for the answer to the next request (RTU frames carry no transaction id). The serial client
    does the same itself before each send."""
    sock = getattr(client, "socket", None)
    if not isinstance(sock, socket.socket):
        return
    timeout = sock.gettimeout()
    try:
        sock.setblocking(False)
        while sock.recv(4096):
            pass
    except OSError:
        pass  # nothing waiting (BlockingIOError), or a broken socket, which the request will report
    finally:
        try:
            sock.settimeout(timeout)
        except OSError:
            pass
