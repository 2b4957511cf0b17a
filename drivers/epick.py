"""Robotiq EPick over Modbus RTU (``pymodbus``): configuration. The driver follows in this module."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from ihvs.schema import StrictModel


class EPickConfig(StrictModel):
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
    activation_timeout_s: float = Field(5.0, gt=0, le=60.0)
    # Absolute kPa as the EPick takes them: 100 = atmosphere, below grips, above blows off.
    grip_pressure_kpa: int = Field(22, ge=0, lt=100)
    min_vacuum_kpa: int = Field(80, ge=0, lt=100)
    grip_timeout_s: float = Field(1.0, gt=0, le=25.5)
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
