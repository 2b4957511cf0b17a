"""Helpers for the calibration tests: what a simulated camera shows, object by object (ground
truth the calibration itself never reads)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest


@pytest.fixture
def segments():
    """``segments(world, role)``: per pixel, the id of the geom camera ``role`` sees (-1: none)."""
    renderers = {}

    def render(world, role: str) -> np.ndarray:
        key = (id(world), role)
        if key not in renderers:
            config = world.camera_configs[role]
            renderers[key] = mujoco.Renderer(world.model, config.height, config.width)
            renderers[key].enable_segmentation_rendering()
        renderer = renderers[key]
        renderer.update_scene(world.data, camera=world.index.cameras[role])
        seg = renderer.render()
        return np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)

    yield render
    for renderer in renderers.values():
        renderer.close()


@pytest.fixture
def seen_by(segments):
    """``seen_by(world, role, geoms)``: the mask of pixels where ``role`` sees any of ``geoms``."""

    def mask(world, role: str, geoms) -> np.ndarray:
        return np.isin(segments(world, role), list(geoms))

    return mask


@pytest.fixture
def moves_with_tool():
    """``moves_with_tool(world)``: the geoms of the tool and of the product it holds."""

    def geoms(world) -> list[int]:
        tool = [g for g in range(world.model.ngeom) if world.model.geom_bodyid[g] == world.index.tool_body]
        held = world.held_product()
        return tool + ([world.index.product_geoms[held]] if held is not None else [])

    return geoms
