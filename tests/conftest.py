"""Fixtures shared by every test: the bundled configs and simulated cells built from them."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"
PRODUCTS = ("led_package", "cable_package")


@pytest.fixture
def sim_cell_path() -> Path:
    return CONFIGS / "cells" / "sim.yaml"


@pytest.fixture
def real_cell_path() -> Path:
    return CONFIGS / "cells" / "real.yaml"


def _product_path(name: str) -> Path:
    return CONFIGS / "products" / f"{name}.yaml"


@pytest.fixture
def product_path():
    """``product_path(name)``: the bundled product config of that name."""
    return _product_path


@pytest.fixture
def product_names():
    return PRODUCTS


@pytest.fixture
def sim_cell_config(sim_cell_path):
    from ihvs.config import load_cell

    return load_cell(sim_cell_path)


@pytest.fixture(params=PRODUCTS)
def product_config(request):
    from ihvs.config import load_product

    return load_product(_product_path(request.param))


@pytest.fixture
def led_config():
    from ihvs.config import load_product

    return load_product(_product_path("led_package"))


@pytest.fixture
def make_world():
    """Build SimWorlds and close their renderers afterwards (each holds GL contexts)."""
    from ihvs.sim.world import SimWorld

    worlds = []

    def make(cell, product, **sim_overrides):
        if sim_overrides:
            cell = cell.model_copy(update={"sim": cell.sim_world.model_copy(update=sim_overrides)})
        world = SimWorld(cell, product)
        worlds.append(world)
        return world

    yield make
    for world in worlds:
        world.close()


@pytest.fixture
def make_cell():
    """Open sim cells (not connected) and release them afterwards."""
    from ihvs.cell import open_cell

    cells = []

    def make(cell_config, product_config):
        cell = open_cell(cell_config, product_config)
        cells.append(cell)
        return cell

    yield make
    for cell in cells:
        cell.disconnect()
        if cell.simulation is not None:
            cell.simulation.close()
