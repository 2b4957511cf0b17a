"""Configuration of the simulated cell: the ``type: sim`` devices and the ``sim:`` section.

Kept free of MuJoCo imports so that configs validate on machines without it.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from ihvs.drivers.limits import ArmLimits
from ihvs.schema import StrictModel
from ihvs.sim.faults import Fault

Vec3 = tuple[float, float, float]


class SimArmConfig(StrictModel):
    type: Literal["sim"]
    limits: ArmLimits
    # The emulated controller trips a protective stop when the TCP lags its own reference by
    # more than this (a joint at its limit, out of reach) ...
    protective_stop_deviation_m: float = Field(0.004, gt=0, le=0.05)
    # ... or when the tool or the held product is pushed harder than this (the UR's force
    # limit), e.g. a product lowered onto a wall. Below the vacuum's ~40 N hold, so a blocked
    # product stays in the hand.
    protective_stop_force_n: float = Field(25.0, gt=0, le=150.0)


class SimGripperConfig(StrictModel):
    type: Literal["sim"]
    grip_timeout_s: float = Field(1.0, gt=0, le=25.5)
    activation_time_s: float = Field(0.2, ge=0, le=5.0)


class SimCameraConfig(StrictModel):
    type: Literal["sim"]
    serial: str = Field(min_length=1)
    width: int = Field(640, ge=64, le=1920)
    height: int = Field(480, ge=64, le=1080)
    fps: int = Field(30, gt=0, le=90)
    timeout_s: float = Field(1.0, gt=0, le=10.0)


class CameraMount(StrictModel):
    """A camera on the tool: position and the point it looks at, both relative to the TCP, in mm,
    along the robot base axes when the tool points straight down (the only orientation used)."""

    pos_mm: Vec3
    look_at_mm: Vec3
    fovy_deg: float = Field(58.0, gt=10, lt=120)  # D405 colour: 87 x 58 degrees at 16:9
    # Rotation about the viewing axis, right-handed about the look direction: a camera mounted
    # turned on its bracket (what ``ihvs calibrate check`` must detect).
    roll_deg: float = Field(0.0, ge=-180, le=180)


class ToolConfig(StrictModel):
    hand_camera: CameraMount = CameraMount(pos_mm=(-60.0, 0.0, 70.0), look_at_mm=(-60.0, 0.0, -100.0))
    inhand_camera: CameraMount = CameraMount(pos_mm=(75.0, 0.0, 10.0), look_at_mm=(20.0, 0.0, -25.0))
    pad_spacing_mm: float = Field(40.0, gt=0, le=200)  # two pads along the product's long axis
    pad_radius_mm: float = Field(9.0, gt=0, le=30)
    pad_height_mm: float = Field(12.0, gt=0, le=60)


class Variation(StrictModel):
    """Knobs that make the sim less clean; all off by default."""

    light_intensity: float = Field(0.0, ge=0, le=0.5)  # relative spread of the key light's brightness
    light_direction_deg: float = Field(0.0, ge=0, le=45)  # spread of its direction
    camera_noise_std: float = Field(0.0, ge=0, le=20)  # Gaussian pixel noise, 0-255 scale
    box_offset_mm: float = Field(0.0, ge=0, le=30)  # box placed off its nominal pose, uniform +-
    label_color_jitter: float = Field(0.0, ge=0, le=0.3)  # relative spread of label colours


class InitialScene(StrictModel):
    """What the world looks like after connect: ``filled`` products already in the box, the next
    one held with ``held_offset_mm`` suction offset above its slot (or waiting at the supply)."""

    filled: int = Field(1, ge=0, le=9)
    held: bool = True
    held_offset_mm: float = Field(0.0, ge=-30, le=30)


class SimWorldConfig(StrictModel):
    timestep_s: float = Field(0.002, gt=0, le=0.01)  # 500 Hz, the UR e-series control rate
    seed: int = 0
    realtime: bool = False  # pace simulated time to the wall clock (for timing benchmarks)
    tool: ToolConfig = ToolConfig()
    variation: Variation = Variation()
    scene: InitialScene = InitialScene()
    faults: list[Fault] = []  # injected into the fakes (sim/faults.py); none by default

    @model_validator(mode="after")
    def _check(self) -> "SimWorldConfig":
        if round(1.0 / self.timestep_s) * self.timestep_s - 1.0 > 1e-9:
            raise ValueError("timestep_s must divide one second evenly (0.002 gives 500 Hz)")
        return self
