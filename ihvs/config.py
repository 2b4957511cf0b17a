"""Cell and product configs: the schema, loading, and the checks that span both files.

A cell YAML says which devices run the cell (``type: sim`` or the real drivers), their limits and
the control loop's settings. A product YAML says what is packed: its size, its box layout, the
suction offset range, the supply pose, and the calibrated crop regions per camera.
A new product is a new product YAML, never new code.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from ihvs.crop import Crop, crop_key
from ihvs.drivers.registry import TYPE_NAMES, ArmConfig, CameraConfig, GripperConfig
from ihvs.errors import ConfigError
from ihvs.schema import StrictModel
from ihvs.sim.config import SimWorldConfig
from ihvs.yamlio import load_model

CAMERA_ROLES = ("hand", "inhand")
# The tool points straight down in this task: TCP z along -Z of the base (rotation vector).
TOOL_DOWN_RV = (math.pi, 0.0, 0.0)

RGB = tuple[int, int, int]


class RetryPolicy(StrictModel):
    """Retries, only where one is safe. There is none after a protective stop, a lost connection
    or a product lost away from the supply: the arm stays stopped and the operator decides."""

    # After a stale or late frame: the arm is stopped, the frame read again, and the loop goes on
    # only if the new one is fresh and on time. A camera that stays frozen or late still aborts.
    frame_rereads: int = Field(1, ge=0, le=3)
    # After a failed grip or a product dropped while lifting it at the supply: it lies there
    # still, so the arm goes back above it and grips again.
    supply_regrips: int = Field(1, ge=0, le=3)


class ControlConfig(StrictModel):
    """The latent P-control loop."""

    rate_hz: float = Field(2.0, gt=0, le=30)  # the paper's 2 Hz
    gain_per_s: float = Field(1.2, gt=0, le=10)  # u = K (x_g - x_t); K * dt < 1 keeps it stable
    max_speed_m_s: float = Field(0.01, gt=0, le=0.05)  # per axis, the paper's action range
    tolerance_mm: float = Field(0.3, gt=0, le=10)
    converge_ticks: int = Field(2, ge=1, le=20)
    max_ticks: int = Field(40, ge=1, le=1000)
    max_missed_deadlines: int = Field(3, ge=1, le=100)
    frame_timeout_s: float = Field(0.5, gt=0, le=5)
    # A frame that reached us this much later after its capture than the camera's best so far is
    # refused as late: the arm would act on where it was, not where it is.
    max_frame_delay_s: float = Field(0.1, gt=0, le=1.0)
    # Between ticks and during moves with a product in the hand, the gripper is checked this
    # often, so that a product lost mid-servo stops the arm well inside one control period.
    watch_hz: float = Field(10.0, ge=1.0, le=100.0)
    # An estimated displacement (goal - x) longer than this is not believed: no trained model
    # sees that far; the loop stops instead of driving there.
    max_displacement_mm: float = Field(100.0, gt=0, le=300)
    retry: RetryPolicy = RetryPolicy()

    @model_validator(mode="after")
    def _stable(self) -> "ControlConfig":
        if self.gain_per_s / self.rate_hz >= 2.0:
            raise ValueError(
                f"gain_per_s {self.gain_per_s} at rate_hz {self.rate_hz} overshoots without bound "
                "(gain/rate must stay below 2; below 1 it does not overshoot)"
            )
        if self.watch_hz < self.rate_hz:
            raise ValueError(f"watch_hz {self.watch_hz} is below rate_hz {self.rate_hz}: the gripper must be checked at least once a tick")
        return self


class Cameras(StrictModel):
    hand: CameraConfig
    inhand: CameraConfig

    @model_validator(mode="after")
    def _distinct(self) -> "Cameras":
        if self.hand.serial == self.inhand.serial:
            raise ValueError(f"hand and inhand cameras have the same serial {self.hand.serial!r}")
        return self


class CellConfig(StrictModel):
    name: str
    arm: ArmConfig
    gripper: GripperConfig
    cameras: Cameras
    control: ControlConfig = ControlConfig()
    sim: SimWorldConfig | None = None

    @property
    def is_sim(self) -> bool:
        return self.arm.type == "sim"

    @property
    def sim_world(self) -> SimWorldConfig:
        """The sim section, defaults filled in when the file has none."""
        return self.sim or SimWorldConfig()

    @model_validator(mode="after")
    def _one_kind(self) -> "CellConfig":
        types = {
            "arm": self.arm.type,
            "gripper": self.gripper.type,
            "cameras.hand": self.cameras.hand.type,
            "cameras.inhand": self.cameras.inhand.type,
        }
        sim = {k for k, v in types.items() if v == "sim"}
        if sim and len(sim) != len(types):
            raise ValueError(
                f"{', '.join(sorted(sim))} are type sim but the rest are real devices: a cell is "
                "either all sim or all real"
            )
        if not sim and self.sim is not None:
            raise ValueError("the 'sim' section is only allowed when the devices are type sim")
        return self


class ProductSize(StrictModel):
    width_mm: float = Field(gt=5, le=400)  # across the row of slots (robot X)
    length_mm: float = Field(gt=5, le=400)  # the long axis, along which suction varies (robot Y)
    height_mm: float = Field(gt=5, le=300)


class Label(StrictModel):
    """The printed label's look (the sim generates its texture from this)."""

    background_rgb: RGB = (236, 232, 220)
    ink_rgb: RGB = (30, 60, 150)
    accent_rgb: RGB = (200, 50, 40)
    pattern_seed: int = 0

    @field_validator("background_rgb", "ink_rgb", "accent_rgb")
    @classmethod
    def _rgb(cls, value: RGB) -> RGB:
        if not all(0 <= c <= 255 for c in value):
            raise ValueError("colour channels must be 0..255")
        return value


class Box(StrictModel):
    slots: int = Field(5, ge=2, le=10)
    clearance_mm: float = Field(gt=0, le=50)  # free play per slot, split on both sides
    wall_height_mm: float = Field(40.0, gt=0, le=300)
    wall_thickness_mm: float = Field(5.0, gt=0, le=30)
    floor_thickness_mm: float = Field(4.0, gt=0, le=30)
    slot0_xy_m: tuple[float, float]  # centre of the first (pre-placed) slot, robot base frame
    table_z_m: float = Field(0.0, ge=-0.05, le=0.5)  # top of the table the box stands on
    color_rgb: RGB = (150, 110, 70)


class Supply(StrictModel):
    """Where the next product waits to be picked (the sequential task's p_pick)."""

    xy_m: tuple[float, float]
    surface_z_m: float = Field(0.0, ge=-0.05, le=0.5)


class Motion(StrictModel):
    servo_clearance_mm: float = Field(15.0, gt=2, le=200)  # held product above the rim and placed neighbours
    release_gap_mm: float = Field(1.0, ge=0, le=10)  # product bottom above the floor at release
    approach_mm: float = Field(30.0, gt=0, le=200)  # above the supply before descending to pick
    # The pads stop this far above the product's top: the suction cups seal across it, and the
    # arm does not press the product into what it stands on.
    pick_gap_mm: float = Field(0.5, ge=0, le=1.5)


CropTable = dict[str, tuple[int, int, int, int]]
_CROP_KEY = re.compile(r"^(?P<serial>.+)@(?P<w>\d+)x(?P<h>\d+)$")


class ProductConfig(StrictModel):
    name: str
    size: ProductSize
    mass_kg: float = Field(0.2, gt=0, le=3.0)  # the UR3e carries 3 kg
    label: Label = Label()
    box: Box
    suction_offset_range_mm: float = Field(10.0, ge=0, le=30)
    supply: Supply
    motion: Motion = Motion()
    crops: dict[Literal["hand", "inhand"], CropTable] = {}

    @model_validator(mode="after")
    def _crops_fit(self) -> "ProductConfig":
        for role, table in self.crops.items():
            for key, values in table.items():
                match = _CROP_KEY.match(key)
                if not match:
                    raise ValueError(f"crops.{role}: key {key!r} must be SERIAL@WIDTHxHEIGHT")
                problems = Crop.from_list(values).problems(int(match["w"]), int(match["h"]))
                if problems:
                    raise ValueError(f"crops.{role}.{key}: " + "; ".join(problems))
        return self

    # Geometry the control code derives from the config (never from the sim).
    @property
    def pitch_m(self) -> float:
        return (self.size.width_mm + self.box.clearance_mm) / 1000.0

    def slot_xy(self, index: int) -> np.ndarray:
        if not 0 <= index < self.box.slots:
            raise ConfigError(f"slot {index} does not exist: the box has slots 0..{self.box.slots - 1}")
        x0, y0 = self.box.slot0_xy_m
        return np.array([x0 + index * self.pitch_m, y0])

    @property
    def floor_z_m(self) -> float:
        return self.box.table_z_m + self.box.floor_thickness_mm / 1000.0

    @property
    def rim_z_m(self) -> float:
        return self.box.table_z_m + self.box.wall_height_mm / 1000.0

    @property
    def servo_z_m(self) -> float:
        """TCP height (pads on the product's top face) while servoing: the held product's bottom
        clears the rim and the tops of placed neighbours (which may stand above the rim)."""
        obstacle = max(self.rim_z_m, self.floor_z_m + self.size.height_mm / 1000.0)
        return obstacle + (self.motion.servo_clearance_mm + self.size.height_mm) / 1000.0

    @property
    def place_z_m(self) -> float:
        return self.floor_z_m + (self.motion.release_gap_mm + self.size.height_mm) / 1000.0

    @property
    def supply_pick_z_m(self) -> float:
        """TCP height to pick a product waiting at the supply."""
        return self.supply.surface_z_m + (self.size.height_mm + self.motion.pick_gap_mm) / 1000.0

    @property
    def box_pick_z_m(self) -> float:
        """TCP height to pick a product standing in its slot (data collection)."""
        return self.floor_z_m + (self.size.height_mm + self.motion.pick_gap_mm) / 1000.0

    def crop_for(self, role: str, serial: str, width: int, height: int, source: str = "") -> Crop:
        key = crop_key(serial, width, height)
        table = self.crops.get(role, {})
        if key not in table:
            known = ", ".join(table) or "none"
            raise ConfigError(
                f"{source or self.name}: no {role} crop for camera {key} (known: {known}); run "
                f"'ihvs calibrate crop --camera {role} --auto --write' for this camera and mode"
            )
        return Crop.from_list(table[key])


def pose(xy, z: float) -> np.ndarray:
    """A tool-down TCP pose at ``xy`` and height ``z``."""
    return np.array([xy[0], xy[1], z, *TOOL_DOWN_RV], dtype=float)


def load_cell(path: str | Path) -> CellConfig:
    return load_model(Path(path), CellConfig, TYPE_NAMES)


def load_product(path: str | Path) -> ProductConfig:
    return load_model(Path(path), ProductConfig, TYPE_NAMES)


def check_cell_product(
    cell: CellConfig, product: ProductConfig, cell_path="cell", product_path="product", require_crops: bool = False,
) -> None:
    """Refuse a pair where the arm could not reach the box or the supply inside its workspace, or
    whose servo speed exceeds the arm's limit; with ``require_crops`` (packing, evaluation), also
    one without a crop that fits each configured camera's serial and colour mode."""
    if cell.control.max_speed_m_s > cell.arm.limits.max_speed_m_s:
        raise ConfigError(
            f"{cell_path}: control.max_speed_m_s {cell.control.max_speed_m_s} exceeds arm.limits.max_speed_m_s "
            f"{cell.arm.limits.max_speed_m_s}: the arm would clip every servo command; lower the servo speed"
        )
    if require_crops:
        for role in CAMERA_ROLES:
            camera = getattr(cell.cameras, role)
            crop = product.crop_for(role, camera.serial, camera.width, camera.height, source=str(product_path))
            problems = crop.problems(camera.width, camera.height)
            if problems:
                raise ConfigError(f"{product_path}: the {role} crop does not fit {cell_path}'s {role} camera: " + "; ".join(problems))
    workspace = cell.arm.limits.workspace
    points = {
        "the supply pick pose": (*product.supply.xy_m, product.supply_pick_z_m),
        "the supply approach pose": (*product.supply.xy_m, product.supply_pick_z_m + product.motion.approach_mm / 1000),
    }
    for k in range(product.box.slots):
        xy = product.slot_xy(k)
        points[f"slot {k} at servo height"] = (*xy, product.servo_z_m)
        points[f"slot {k} at place height"] = (*xy, product.place_z_m)
    # Servoing wanders around each slot by up to the suction range plus the walk's reach.
    margin = (product.suction_offset_range_mm + 15.0) / 1000.0
    for name, p in points.items():
        if not workspace.contains(p):
            raise ConfigError(
                f"{cell_path}: arm.limits.workspace {list(workspace.min_m)}..{list(workspace.max_m)} "
                f"does not contain {name} {np.round(p, 3).tolist()} of {product_path}: widen the "
                "workspace (if the cell is clear there) or move the box"
            )
    for k in range(product.box.slots):
        for dx in (-margin, margin):
            for dy in (-margin, margin):
                x, y = product.slot_xy(k) + (dx, dy)
                if not workspace.contains((x, y, product.servo_z_m)):
                    raise ConfigError(
                        f"{cell_path}: arm.limits.workspace leaves no room to servo around slot {k} of "
                        f"{product_path} (needs +-{margin * 1000:.0f} mm around it): widen it or move the box"
                    )
