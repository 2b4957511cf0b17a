"""Intel RealSense D405 colour stream (``pyrealsense2``): configuration. The driver follows here."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from ihvs.schema import StrictModel


class D405Config(StrictModel):
    type: Literal["d405"]
    serial: str = Field(min_length=1)
    width: int = Field(1280, gt=0)
    height: int = Field(720, gt=0)
    fps: int = Field(30, gt=0, le=90)
    format: Literal["rgb8", "bgr8"] = "rgb8"
    # Locked for training and run time alike: auto exposure would drift the latent with the light.
    exposure: float = Field(8500.0, gt=0)
    gain: float = Field(16.0, ge=0)
    white_balance: float = Field(4600.0, gt=0)
    timeout_s: float = Field(1.0, gt=0, le=10.0)
