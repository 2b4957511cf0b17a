"""Fixtures for the learning core: a synthetic cell, product configs with crops, small datasets.

The synthetic cell implements the device interfaces on a flat world: the hand camera sees a
fixed textured plane shifted by the TCP position (3 px per mm), the in-hand camera sees the
product's label shifted by the suction offset (5 px per mm). It has the geometry the model must
learn and none of the physics, so collection, training and the checkpoint can be tested in
seconds, independently of the MuJoCo cell.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from ihvs.cell import BuildContext, Cell
from ihvs.config import load_cell, load_product
from ihvs.drivers.base import (
    Arm,
    Camera,
    ColorMode,
    Frame,
    GripError,
    GripperStatus,
    VacuumGripper,
    VacuumState,
)
from ihvs.yamlio import read_yaml, write_yaml

REPO = Path(__file__).resolve().parents[2]
SIM_CELL = REPO / "configs" / "cells" / "sim.yaml"
PRODUCTS = REPO / "configs" / "products"
HAND_PX_PER_MM = 3.0
INHAND_PX_PER_MM = 5.0
# Crops for the sim cell's 424 x 240 frames, as a calibration would write them. The hand crop
# keeps the placed neighbour and the free space, not the held product at the right of the view;
# the in-hand crop keeps the product's face, not the background below it.
SIM_CROPS = {
    "led_package": {"hand": [100, 0, 170, 240], "inhand": [0, 20, 424, 160]},
    "cable_package": {"hand": [60, 0, 185, 240], "inhand": [0, 30, 424, 195]},
}
SYNTHETIC_CROPS = {"hand": [112, 20, 200, 200], "inhand": [62, 20, 300, 200]}


def write_product_with_crops(source: Path, out: Path, crops: dict[str, list[int]], cell_path: Path = SIM_CELL) -> Path:
    """A copy of a product YAML with crop regions for the cell's cameras."""
    cell = load_cell(cell_path)
    document = read_yaml(source)
    table = {}
    for role, region in crops.items():
        camera = getattr(cell.cameras, role)
        table[role] = {f"{camera.serial}@{camera.width}x{camera.height}": list(region)}
    document["crops"] = table
    write_yaml(out, document)
    return out


class PlaneWorld:
    """The state shared by the synthetic devices: time, TCP motion, the held product."""

    def __init__(self, product, seed: int = 0):
        self.product = product
        self.time = 0.0
        self.position = np.array([*product.slot_xy(1), product.servo_z_m + 0.05])
        self.velocity = np.zeros(3)
        self.held_offset_mm: float | None = None
        rng = np.random.default_rng(seed)
        # The plane around slot 1: +-200 mm; pixel (u, v) <-> world x right, y up.
        self.centre = product.slot_xy(1)
        size = int(400 * HAND_PX_PER_MM)
        texture = np.full((size, size, 3), 120, np.uint8)
        for _ in range(220):
            p0 = rng.integers(0, size, 2)
            p1 = p0 + rng.integers(10, 120, 2)
            cv2.rectangle(texture, tuple(int(v) for v in p0), tuple(int(v) for v in p1), tuple(int(c) for c in rng.integers(20, 235, 3)), -1)
        self.texture = cv2.GaussianBlur(texture, (0, 0), 1.5)
        from ihvs.sim.labels import label_texture

        length_px = int(product.size.length_mm * INHAND_PX_PER_MM)
        width_px = int(product.size.width_mm * INHAND_PX_PER_MM)
        self.label = cv2.resize(label_texture(product.label), (length_px, width_px), interpolation=cv2.INTER_AREA)

    def advance(self, t: float) -> None:
        if t > self.time:
            self.position = self.position + self.velocity * (t - self.time)
            self.time = t

    def render_hand(self, width: int, height: int) -> np.ndarray:
        size = self.texture.shape[0]
        offset = (self.position[:2] - self.centre) * 1000.0 * HAND_PX_PER_MM
        # Texture pixel of the image centre; image up is world +y.
        cu, cv = size / 2 + offset[0], size / 2 - offset[1]
        matrix = np.float32([[1, 0, cu - width / 2], [0, 1, cv - height / 2]])
        return cv2.warpAffine(self.texture, matrix, (width, height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)

    def render_inhand(self, width: int, height: int) -> np.ndarray:
        canvas = np.full((height, width, 3), 60, np.uint8)
        if self.held_offset_mm is None:
            return canvas
        h, w = self.label.shape[:2]
        # The pads sit offset mm along +y of the product: the label appears shifted the other way.
        shift = -self.held_offset_mm * INHAND_PX_PER_MM
        matrix = np.float32([[1, 0, width / 2 - w / 2 + shift], [0, 1, height / 2 - h / 2]])
        return cv2.warpAffine(self.label, matrix, (width, height), borderMode=cv2.BORDER_CONSTANT, borderValue=(60, 60, 60))


class PlaneClock:
    def __init__(self, world: PlaneWorld):
        self.world = world

    def now(self) -> float:
        return self.world.time

    def sleep_until(self, t: float) -> None:
        self.world.advance(t)


class PlaneArm(Arm):
    def __init__(self, world: PlaneWorld, limits):
        super().__init__("arm", limits)
        self.world = world
        self.sent: list[np.ndarray] = []
        self.stops = 0

    def _connect(self) -> None: ...

    def _disconnect(self) -> None: ...

    def _health(self) -> dict:
        return {}

    def _tcp_pose(self) -> np.ndarray:
        return np.array([*self.world.position, np.pi, 0.0, 0.0])

    def _speed_l(self, velocity, acceleration) -> None:
        self.sent.append(np.array(velocity))
        self.world.velocity = np.array(velocity[:3])

    def _stop(self) -> None:
        self.stops += 1
        self.world.velocity = np.zeros(3)

    def _move_l(self, pose, speed, acceleration) -> None:
        distance = float(np.linalg.norm(pose[:3] - self.world.position))
        self.world.velocity = np.zeros(3)
        self.world.advance(self.world.time + distance / speed)
        self.world.position = np.array(pose[:3], dtype=float)


class PlaneGripper(VacuumGripper):
    def __init__(self, world: PlaneWorld):
        super().__init__("gripper")
        self.world = world

    def _connect(self) -> None: ...

    def _disconnect(self) -> None: ...

    def _health(self) -> dict:
        return {}

    def _activate(self, timeout_s):
        return self._status()

    def _grip(self, timeout_s):
        product = self.world.product
        top = product.floor_z_m + product.size.height_mm / 1000.0
        if abs(self.world.position[2] - top) > 0.002:
            raise GripError("no object at the pads", self.name)
        self.world.held_offset_mm = (self.world.position[1] - product.slot_xy(1)[1]) * 1000.0
        return self._status()

    def _release(self, active):
        self.world.held_offset_mm = None
        return self._status()

    def _status(self):
        held = self.world.held_offset_mm is not None
        return GripperStatus(True, held, VacuumState.GRIPPING if held else VacuumState.STANDBY, -78.0 if held else 0.0)


class PlaneCamera(Camera):
    def __init__(self, world: PlaneWorld, role: str, config):
        super().__init__(f"{role} camera", config.serial, ColorMode(config.width, config.height, config.fps))
        self.world, self.role = world, role
        self._count = 0

    def _connect(self) -> None: ...

    def _disconnect(self) -> None: ...

    def _health(self) -> dict:
        return {}

    def _read(self, timeout_s: float) -> Frame:
        self.world.advance(self.world.time + 1.0 / self.color_mode.fps)  # waiting for the next frame
        self._count += 1
        mode = self.color_mode
        render = self.world.render_hand if self.role == "hand" else self.world.render_inhand
        return Frame(render(mode.width, mode.height), self.world.time, self._count, self.serial)


def plane_cell(cell_config, product, seed: int = 0) -> Cell:
    """A built, unconnected cell of synthetic devices."""
    world = PlaneWorld(product, seed)
    cameras = {role: PlaneCamera(world, role, getattr(cell_config.cameras, role)) for role in ("hand", "inhand")}
    return Cell(PlaneArm(world, cell_config.arm.limits), PlaneGripper(world), cameras, PlaneClock(world), BuildContext(cell_config, product))


def tiny_model_config(path: Path, **training) -> Path:
    """A model config for seconds-long training runs (small nets, few epochs)."""
    document = read_yaml(REPO / "configs" / "models" / "ihvs.yaml")
    document["z_dim"] = 2
    document["network"]["encoder_channels"] = [8, 16, 16, 16]
    document["network"]["decoder_channels"] = [16, 16, 16, 8]
    document["network"]["decoder_hidden_units"] = 32
    settings = {"epochs": 3, "batch_size": 8, "goal_batch_size": 4, "kl_warmup_epochs": 1, "threads": 1, **training}
    for key, value in settings.items():
        document["training"][key] = value
    write_yaml(path, document)
    return path


@pytest.fixture(scope="session")
def make_plane_cell():
    """``make_plane_cell(cell_config, product)``: a built, unconnected synthetic cell."""
    return plane_cell


@pytest.fixture(scope="session")
def synthetic_crops():
    return SYNTHETIC_CROPS


@pytest.fixture(scope="session")
def sim_crops():
    return SIM_CROPS


@pytest.fixture(scope="session")
def write_product():
    """``write_product(name, out, crops)``: a bundled product config with these crops, at ``out``."""

    def write(name: str, out: Path, crops: dict) -> Path:
        return write_product_with_crops(PRODUCTS / f"{name}.yaml", out, crops)

    return write


@pytest.fixture(scope="session")
def model_cell_config():
    return load_cell(SIM_CELL)


@pytest.fixture(scope="session")
def led_product_path(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("products") / "led_package.yaml"
    return write_product_with_crops(PRODUCTS / "led_package.yaml", out, SYNTHETIC_CROPS)


@pytest.fixture(scope="session")
def led_product(led_product_path):
    return load_product(led_product_path)


@pytest.fixture(scope="session")
def plane_dataset(tmp_path_factory, model_cell_config, led_product) -> Path:
    """Six synthetic episodes of eight steps, collected with the real collection code."""
    from ihvs.collect import CollectSettings, collect

    out = tmp_path_factory.mktemp("data") / "plane"
    collect(plane_cell(model_cell_config, led_product), led_product, out, episodes=6, seed=3, settings=CollectSettings(steps=8), progress=False)
    return out


@pytest.fixture(scope="session")
def make_tiny_config():
    """``make_tiny_config(path, **training)``: write a small model config for quick runs."""
    return tiny_model_config


@pytest.fixture(scope="session")
def tiny_config_path(tmp_path_factory) -> Path:
    return tiny_model_config(tmp_path_factory.mktemp("models") / "tiny.yaml")


@pytest.fixture(scope="session")
def trained_tiny(tmp_path_factory, plane_dataset, tiny_config_path):
    """A model trained for a few epochs on the synthetic dataset (for checkpoint tests)."""
    from ihvs.methods import train
    from ihvs.training import TrainRequest

    out = tmp_path_factory.mktemp("trained") / "tiny.safetensors"
    return train("ihvs", TrainRequest(data=plane_dataset, out=out, model_config=tiny_config_path, progress=False))



@pytest.fixture(autouse=True)
def _keep_torch_threads():
    """``IhvsModel.load`` sets torch's thread count for the process: restore it after each test,
    so that tests elsewhere in the session run as they would alone."""
    import torch

    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)
