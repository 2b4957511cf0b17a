"""Robotiq EPick vacuum gripper over Modbus RTU (``pymodbus`` 3.x).

Two links reach the gripper: a USB-RS485 adapter (``transport: serial``) or the UR tool flange,
whose RS-485 URCap forwards /dev/ttyTool raw on a TCP port (``transport: rtu_tcp``: RTU framing
over TCP). The register map lives in ``epick_registers``, the wire in ``epick_link``.

    gripper = EPickGripper.from_config(cell.gripper, "gripper", context)
    with gripper:
        gripper.activate()
        gripper.grip()          # GripError if nothing is picked
        gripper.require_object()
        gripper.release()
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from typing import Callable, Literal

from pydantic import Field, model_validator

from ihvs.drivers import epick_registers as regs
from ihvs.drivers.epick_link import ModbusRTULink
from ihvs.drivers.base import GripperStatus, VacuumGripper, VacuumState
from ihvs.drivers.errors import (
    ConnectionLostError,
    CorruptFrameError,
    DeviceError,
    DeviceTimeoutError,
    GripError,
    GripperFaultError,
    GripTimeoutError,
    UnreachableError,
)
from ihvs.schema import StrictModel

log = logging.getLogger(__name__)

# How often the driver's own wait loops poll the status: a few gripper cycles, well below the
# grip and activation timeouts.
_WAIT_POLL_S = 0.02
# Margin on top of the gripper's own grip timeout before the driver gives up waiting for it.
_GRIP_MARGIN_S = 0.5
_OBJECT_TEXT = {
    regs.OBJ_REGULATING: "regulating (no detection yet)",
    regs.OBJ_AT_MIN_VACUUM: "object detected (minimum vacuum reached)",
    regs.OBJ_AT_MAX_VACUUM: "object detected (requested vacuum reached)",
    regs.OBJ_NONE: "no object",
}


class EPickConfig(StrictModel):
    """``gripper: {type: epick, transport: ...}``: the link, the unit id, and the grip parameters."""

    type: Literal["epick"]
    transport: Literal["serial", "rtu_tcp"]
    # transport: serial (USB-RS485 adapter)
    device: str | None = None
    baudrate: int = Field(115200, gt=0)
    # transport: rtu_tcp (the UR tool RS-485 URCap forwards /dev/ttyTool on this port)
    host: str | None = None
    port: int = Field(54321, gt=0, lt=65536)
    unit_id: int = Field(9, ge=1, le=247)
    timeout_s: float = Field(0.5, gt=0, le=10.0)
    # Extra attempts per request after a timeout or a corrupted answer; commands are idempotent.
    retries: int = Field(1, ge=0, le=5)
    activation_timeout_s: float = Field(5.0, gt=0, le=60.0)
    # Absolute kPa as the EPick takes them: 100 = atmosphere, below grips, above blows off.
    grip_pressure_kpa: int = Field(22, ge=0, lt=100)
    min_vacuum_kpa: int = Field(80, ge=0, lt=100)
    grip_timeout_s: float = Field(1.0, gt=0, le=25.5)
    release_timeout_s: float = Field(1.0, gt=0, le=10.0)
    poll_hz: float = Field(5.0, ge=2.0, le=50.0)  # keep-alive: the EPick faults after 1 s of silence

    @model_validator(mode="after")
    def _transport_keys(self) -> "EPickConfig":
        if self.transport == "serial" and not self.device:
            raise ValueError("transport serial needs 'device' (for example /dev/ttyUSB0)")
        if self.transport == "rtu_tcp" and not self.host:
            raise ValueError("transport rtu_tcp needs 'host' (the UR controller's address)")
        if self.grip_pressure_kpa >= self.min_vacuum_kpa:
            raise ValueError(
                f"grip_pressure_kpa {self.grip_pressure_kpa} must be below min_vacuum_kpa "
                f"{self.min_vacuum_kpa} (absolute kPa: lower is stronger vacuum)"
            )
        return self


class EPickGripper(VacuumGripper):
    """The EPick behind ``VacuumGripper``. A background thread polls the status at ``poll_hz`` so
    the gripper never sees the 1 s of silence after which it faults, and notices a lost product.

    ``client_factory(config, trace_packet)`` may replace the pymodbus client construction.
    Disconnecting never releases: a product held when the program ends stays held.
    """

    def __init__(self, name: str, config: EPickConfig, client_factory: Callable | None = None):
        super().__init__(name)
        self.config = config
        self._line = ModbusRTULink(config, name, client_factory)
        self._stop_polling = threading.Event()
        self._poll_thread: threading.Thread | None = None
        self._holding = False
        self._last_raw: regs.RawStatus | None = None
        self._poll_failures = 0
        self.object_lost_at: float | None = None  # monotonic time the poll saw the product go

    @classmethod
    def from_config(cls, config: EPickConfig, name: str, context) -> "EPickGripper":
        return cls(name, config)

    @property
    def link(self) -> str:
        return self._line.where

    # ----------------------------------------------------------------- life cycle
    def _connect(self) -> None:
        self._line.open()
        try:
            raw = self._read_status()
        except CorruptFrameError as exc:
            self._line.close()
            raise CorruptFrameError(
                f"{exc} (at connect: a wrong baud rate or a missing RS-485 termination garbles every answer)", self.name
            ) from None
        except ConnectionLostError as exc:
            self._line.close()
            raise UnreachableError(
                f"{exc}. Nothing answered as unit {self.config.unit_id}: check gripper.unit_id (the EPick "
                f"ships as 9), that the gripper is powered (tool voltage 24 V) and its cable; {self._line.hint()}",
                self.name,
            ) from None
        except BaseException:
            self._line.close()
            raise
        self._holding = raw.object_detected
        self._stop_polling.clear()
        self._poll_thread = threading.Thread(target=self._poll, name=f"{self.name} keep-alive", daemon=True)
        self._poll_thread.start()

    def _disconnect(self) -> None:
        self._stop_polling.set()
        if self._poll_thread is not None:
            self._poll_thread.join(timeout=2 * self.config.timeout_s * (self.config.retries + 1) + 1.0)
            self._poll_thread = None
        self._line.close()

    # ----------------------------------------------------------------- commands
    def _activate(self, timeout_s: float | None) -> GripperStatus:
        timeout = timeout_s or self.config.activation_timeout_s
        deadline = time.monotonic() + timeout
        raw = self._read_status()
        if raw.ready and not regs.is_major_fault(raw.gFLT):
            return self._to_status(raw)  # already active: a reset would drop a held product
        # rACT 0 first: the only way to clear a fault, and a fresh start for the activation.
        self._write(regs.Command.reset())
        self._wait_until("reset before activation", deadline, lambda r: not r.gACT and r.gSTA == 0)
        self._write(regs.Command(activate=True, go=True, pressure_kpa=regs.PASSIVE_RELEASE_KPA))

        def activated(r: regs.RawStatus) -> bool:
            if r.gFLT:
                raise self._fault(r, "while activating")
            return r.ready

        raw = self._wait_until("activation (gSTA = 3)", deadline, activated)
        self._holding = False
        return self._to_status(raw)

    def _grip(self, timeout_s: float | None) -> GripperStatus:
        c = self.config
        grip_timeout = min(timeout_s or c.grip_timeout_s, 25.5)
        command = regs.Command(
            activate=True,
            go=True,
            pressure_kpa=c.grip_pressure_kpa,
            timeout_100ms=max(1, round(grip_timeout * 10)),
            min_vacuum_kpa=c.min_vacuum_kpa,
        )
        deadline = time.monotonic() + grip_timeout + _GRIP_MARGIN_S + 2 * c.timeout_s
        # rGTO 0 then 1, each acknowledged: the status that follows belongs to this grip and not
        # to an earlier request with the same parameters.
        self._write(dataclasses.replace(command, go=False))
        self._wait_until("the gripper to take the stop request", deadline, lambda r: self._check_minor(r) and not r.gGTO)
        self._write(command)

        def gripped(r: regs.RawStatus) -> bool:
            if not (r.gGTO and r.gPR == command.pressure_kpa):
                return False  # not yet taken
            if r.gFLT == 0x6:
                raise GripTimeoutError(
                    f"{self.name}: {regs.fault_text(6)} ({grip_timeout:.1f} s, pressure "
                    f"{r.pressure_kpa:+d} kPa): nothing picked; check the product is under the pads",
                    self.name,
                    code=6,
                )
            if r.gFLT:
                raise self._fault(r, "while gripping")
            if r.gOBJ == regs.OBJ_NONE:
                raise GripError(
                    f"{self.name}: no object detected (pressure {r.pressure_kpa:+d} kPa, needs below "
                    f"{c.min_vacuum_kpa - regs.ATMOSPHERE_KPA:+d} kPa): nothing picked",
                    self.name,
                )
            return r.object_detected

        try:
            raw = self._wait_until("an object to be detected", deadline, gripped)
        except DeviceTimeoutError as exc:
            raise GripError(f"{exc}: nothing picked", self.name) from None
        self._holding = True
        self.object_lost_at = None
        return self._to_status(raw)

    def _release(self, active: bool) -> GripperStatus:
        pressure = regs.ACTIVE_RELEASE_KPA if active else regs.PASSIVE_RELEASE_KPA
        self._holding = False
        self._write(regs.Command(activate=True, go=True, pressure_kpa=pressure, min_vacuum_kpa=self.config.min_vacuum_kpa))
        deadline = time.monotonic() + self.config.release_timeout_s

        def released(r: regs.RawStatus) -> bool:
            if r.gFLT:
                raise self._fault(r, "while releasing")
            return r.gPR == pressure and (r.gOBJ == regs.OBJ_NONE or r.gPO >= self.config.min_vacuum_kpa)

        return self._to_status(self._wait_until(f"{'active' if active else 'passive'} release", deadline, released))

    def _status(self) -> GripperStatus:
        raw = self._read_status()
        if regs.is_major_fault(raw.gFLT):
            raise self._fault(raw, "")
        self._note_lost(raw)
        return self._to_status(raw)

    def _health(self) -> dict:
        raw = self._read_status()
        return {
            "link": self.link,
            "activated": raw.ready,
            "vacuum": VacuumState(raw.gVAS).name.lower(),
            "object": _OBJECT_TEXT[raw.gOBJ],
            "pressure_kpa": raw.pressure_kpa,
            "fault": raw.gFLT,
            "fault_text": regs.fault_text(raw.gFLT),
            "faults": [f"fault 0x{raw.gFLT:X}: {regs.fault_text(raw.gFLT)}"] if raw.gFLT else [],
        }

    @property
    def last_status(self) -> GripperStatus | None:
        """The keep-alive poll's latest reading (no request on the line)."""
        raw = self._last_raw
        return None if raw is None else self._to_status(raw)

    # ----------------------------------------------------------------- helpers
    def _to_status(self, raw: regs.RawStatus) -> GripperStatus:
        return GripperStatus(
            activated=raw.ready,
            object_detected=raw.object_detected,
            vacuum=VacuumState(raw.gVAS),
            pressure_kpa=float(raw.pressure_kpa),
            fault=raw.gFLT,
            fault_text=regs.fault_text(raw.gFLT) if raw.gFLT else "",
        )

    def _fault(self, raw: regs.RawStatus, when: str) -> GripperFaultError:
        what = f" {when}" if when else ""
        reset = " (reset with activate())" if regs.is_major_fault(raw.gFLT) else ""
        return GripperFaultError(
            f"{self.name} reports fault 0x{raw.gFLT:X}{what}: {regs.fault_text(raw.gFLT)}{reset}",
            self.name,
            code=raw.gFLT,
        )

    def _check_minor(self, raw: regs.RawStatus) -> bool:
        # A fault left from an earlier action (grip timeout, porous) does not stop a new grip; one
        # that means the gripper cannot act does.
        if raw.gFLT and raw.gFLT not in (0x3, 0x6):
            raise self._fault(raw, "before gripping")
        return True

    def _wait_until(self, what: str, deadline: float, done: Callable[[regs.RawStatus], bool]) -> regs.RawStatus:
        while True:
            raw = self._read_status()
            if done(raw):
                return raw
            if time.monotonic() >= deadline:
                raise DeviceTimeoutError(
                    f"{self.name}: timed out waiting for {what} (last status: gSTA={raw.gSTA} gOBJ={raw.gOBJ} "
                    f"gVAS={raw.gVAS} gFLT=0x{raw.gFLT:X} pressure {raw.pressure_kpa:+d} kPa)",
                    self.name,
                )
            time.sleep(_WAIT_POLL_S)

    def _note_lost(self, raw: regs.RawStatus) -> None:
        if self._holding and not raw.object_detected:
            self._holding = False
            self.object_lost_at = time.monotonic()
            log.warning("%s lost the product (pressure %+d kPa)", self.name, raw.pressure_kpa)

    def _poll(self) -> None:
        period = 1.0 / self.config.poll_hz
        while not self._stop_polling.wait(period):
            try:
                raw = self._read_status()
            except DeviceError as exc:
                self._poll_failures += 1
                if self._poll_failures == 1:
                    log.warning("%s keep-alive poll failed: %s", self.name, exc)
                continue
            except Exception as exc:  # noqa: BLE001  (a dying poll thread would let the gripper fault)
                log.exception("%s keep-alive poll: unexpected error: %s", self.name, exc)
                continue
            self._poll_failures = 0
            self._note_lost(raw)

    # ----------------------------------------------------------------- the wire
    def _read_status(self) -> regs.RawStatus:
        registers = self._line.read_input_registers("status read", regs.STATUS_ADDRESS, regs.REGISTER_COUNT)
        raw = regs.RawStatus.from_registers(registers)
        self._last_raw = raw
        return raw

    def _write(self, command: regs.Command) -> None:
        self._line.write_registers("command write", regs.COMMAND_ADDRESS, command.registers())
