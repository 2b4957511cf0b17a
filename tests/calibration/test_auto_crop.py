"""Auto crops on the simulated cell, checked against what the sim knows each pixel shows."""

from __future__ import annotations

import numpy as np
import pytest

from ihvs.calibration.capture import auto_hand_crop, auto_inhand_crop
from ihvs.calibration.scenes import SimStager, go_to, goal_pose, offset
from ihvs.crop import Crop


def _inside(crop: Crop, shape) -> np.ndarray:
    mask = np.zeros(shape[:2], bool)
    mask[crop.y : crop.y + crop.h, crop.x : crop.x + crop.w] = True
    return mask


@pytest.fixture
def cell(sim_cell_config, product_config, make_cell):
    cell = make_cell(sim_cell_config, product_config)
    cell.connect()
    return cell


def test_the_inhand_crop_holds_the_held_product_at_every_suction_offset(cell, product_config, seen_by):
    result = auto_inhand_crop(cell, product_config, SimStager(cell.simulation))
    crop, world = result.crop, cell.simulation
    assert crop.problems(424, 240) == []
    inside = _inside(crop, (240, 424))
    reach = product_config.suction_offset_range_mm
    for suction in (-reach, -0.6 * reach, -0.25 * reach, 0.0, 0.4 * reach, reach):  # mostly offsets it never saw
        world.reset_scene(filled=1, held=True, held_offset_mm=suction, tcp_xy=product_config.slot_xy(1))
        held = seen_by(world, "inhand", [world.index.product_geoms[world.held_product()]])
        assert held.mean() > 0.3, "the in-hand camera should see the held product"
        assert (held & ~inside).sum() <= 0.002 * held.sum(), suction
        assert held[inside].mean() > 0.7, "the crop should be mostly the product, not the background"


def test_the_hand_crop_shows_the_free_edge_and_leaves_out_the_tool_held_product_and_what_lies_beyond(
    cell, product_config, segments, seen_by, moves_with_tool
):
    result = auto_hand_crop(cell, product_config, SimStager(cell.simulation))
    crop, world = result.crop, cell.simulation
    assert crop.problems(424, 240) == []
    inside = _inside(crop, (240, 424))
    box_wall = [world.model.geom("box_wall_xneg").id]
    reach = product_config.suction_offset_range_mm
    # Stage 3 and offset +0.6 of the range were never seen by the auto crop.
    for stage in (1, 3):
        for suction in (-reach, 0.6 * reach):
            world.reset_scene(filled=stage, held=True, held_offset_mm=suction)
            goal = goal_pose(product_config, stage, suction)
            beyond = box_wall if stage == 1 else [world.index.product_geoms[stage - 2]]
            for dx, dy in ((0, 0), (-10, -10), (-10, 10), (10, -10), (10, 10)):
                go_to(cell.arm, offset(goal, dx, dy))
                shown = segments(world, "hand")[inside]
                assert not np.isin(shown, moves_with_tool(world)).any(), (stage, suction, dx, dy)
                assert not np.isin(shown, beyond).any(), (stage, suction, dx, dy)
    world.reset_scene(filled=2, held=True)
    previous = seen_by(world, "hand", [world.index.product_geoms[1]])
    free_edge = int(np.flatnonzero(previous.any(axis=0)).max())  # its side toward the free slot
    assert crop.x <= free_edge < crop.x + crop.w
    assert previous[inside].mean() > 0.7
