"""UR3e over RTDE (``ur_rtde``): configuration. The driver itself follows in this module."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from ihvs.drivers.limits import ArmLimits
from ihvs.schema import StrictModel


class UR3eRTDEConfig(StrictModel):
    type: Literal["ur3e_rtde"]
    host: str = Field(min_length=1)
    # RTDE control frequency; the e-series runs its controller at 500 Hz.
    frequency_hz: float = Field(500.0, gt=0, le=500.0)
    # The controller stops the arm if we fall silent for longer than 1/watchdog_hz.
    watchdog_hz: float = Field(10.0, ge=1.0, le=500.0)
    connect_timeout_s: float = Field(5.0, gt=0, le=60.0)
    limits: ArmLimits
