"""The stage check: a crop on the previous product's free edge makes stages 1 to 4 look alike;
one that shows the wall or an older neighbour, or the whole frame, does not."""

from __future__ import annotations

import numpy as np
import pytest

from ihvs.calibration.scenes import SimStager
from ihvs.calibration.stages import ALIKE_SHARE, STAGES, stage_check
from ihvs.crop import Crop


@pytest.fixture
def cell(sim_cell_config, product_config, make_cell):
    cell = make_cell(sim_cell_config, product_config)
    cell.connect()
    return cell


def test_the_stored_paper_style_crop_makes_the_stages_alike(cell, product_config):
    crop = product_config.crop_for("hand", "SIM-HAND-01", 424, 240)
    check = stage_check(cell, product_config, crop, SimStager(cell.simulation))
    assert sorted(check.stage_diff) == list(STAGES[1:]) and check.poses_compared == 5
    assert check.ratio < ALIKE_SHARE and check.alike and check.warning() is None
    assert min(check.shift_diff.values()) > 2.0  # a 1 mm move shows clearly through the crop
    assert check.report()[-1].endswith(": alike")


def test_the_full_frame_does_not_make_the_stages_alike(cell, product_config):
    check = stage_check(cell, product_config, Crop(0, 0, 424, 240), SimStager(cell.simulation), with_starts=False)
    assert check.ratio > 2.0 and not check.alike
    assert "NOT alike" in check.report()[-1]
    assert "one model will not serve every stage" in check.warning()


def test_a_crop_that_sees_past_the_previous_product_from_a_start_pose_is_not_alike(cell, product_config, seen_by):
    """A crop starting just inside the previous product's far edge: alike at the goal, but not
    once the arm starts 10 mm off it and the wall or older neighbour shifts into view."""
    world = cell.simulation
    world.reset_scene(filled=2, held=True)
    far_edge = int(np.flatnonzero(seen_by(world, "hand", [world.index.product_geoms[1]]).any(axis=0)).min())
    stored = product_config.crop_for("hand", "SIM-HAND-01", 424, 240)
    near = Crop(far_edge + 6, stored.y, stored.x + stored.w - far_edge - 6, stored.h)
    stager = SimStager(world)
    assert stage_check(cell, product_config, near, stager, with_starts=False).alike
    assert not stage_check(cell, product_config, near, stager).alike
