"""``ihvs calibrate`` end to end on the simulated cell, and the operator prompts of the real cell."""

from __future__ import annotations

import re
import shutil

import cv2
import pytest

from ihvs.calibration.scenes import OperatorStager, Scene
from ihvs.cli import main
from ihvs.config import CAMERA_ROLES, load_cell, load_product
from ihvs.errors import ConfigError


@pytest.fixture
def led_copy(tmp_path, product_path):
    path = tmp_path / "led.yaml"
    shutil.copy(product_path("led_package"), path)
    return path


def _trained_with(cell, product) -> dict:
    """The part of a checkpoint's metadata that says which cameras, crops and product it fits."""
    cameras = {role: getattr(cell.cameras, role) for role in CAMERA_ROLES}
    return {
        "product_name": product.name,
        "product": product.model_dump(mode="json"),
        "cameras": {role: {"serial": c.serial, "width": c.width, "height": c.height, "fps": c.fps} for role, c in cameras.items()},
        "crops": {role: product.crop_for(role, c.serial, c.width, c.height).as_list() for role, c in cameras.items()},
    }


def test_auto_write_stores_the_crop_and_a_model_trained_before_stops_naming_the_change(
    tmp_path, sim_cell_path, led_copy, capsys
):
    from ihvs.checkpoint import check_compatible
    from ihvs.errors import CheckpointError

    cell = load_cell(sim_cell_path)
    before = load_product(led_copy)
    trained = _trained_with(cell, before)
    check_compatible(trained, cell, before)  # fits before the change
    out = tmp_path / "previews"
    code = main(["calibrate", "crop", "--cell", str(sim_cell_path), "--product", str(led_copy), "--camera", "inhand",
                 "--auto", "--write", "--out", str(out)])
    printed = capsys.readouterr().out
    assert code == 0
    after = load_product(led_copy)
    new = list(after.crops["inhand"]["SIM-INHAND-01@424x240"])
    old = list(before.crops["inhand"]["SIM-INHAND-01@424x240"])
    assert new != old and f"inhand crop for SIM-INHAND-01@424x240 (proposed): {new}" in printed
    assert f"stored crops.inhand.SIM-INHAND-01@424x240 = {new}" in printed
    assert after.crops["hand"] == before.crops["hand"]
    assert "# the pads land up to +-10 mm off centre along the long axis" in led_copy.read_text()
    preview = cv2.imread(str(out / "inhand_crop.png"))
    assert preview.shape == (240 + 22, 424 + 8 + 240, 3)
    assert cv2.imread(str(out / "inhand_auto_masks.png")).shape == preview.shape
    with pytest.raises(CheckpointError) as error:
        check_compatible(trained, cell, after)
    assert f"inhand crop {old} -> {new}" in str(error.value) and "retrain" in str(error.value)


def test_a_hand_region_gets_a_preview_and_the_stage_check(tmp_path, sim_cell_path, product_path, capsys):
    product = load_product(product_path("cable_package"))
    roi = list(product.crops["hand"]["SIM-HAND-01@424x240"])
    code = main(["calibrate", "crop", "--cell", str(sim_cell_path), "--product", str(product_path("cable_package")),
                 "--camera", "hand", "--roi", ",".join(map(str, roi)), "--out", str(tmp_path)])
    printed = capsys.readouterr().out
    assert code == 0
    assert f"hand crop for SIM-HAND-01@424x240 (given): {roi}" in printed
    for stage in (2, 3, 4):
        assert f"stage {stage} vs stage 1: " in printed
    assert "1 mm move at stage 1: X " in printed and printed.count(": alike") == 1 and "warning" not in printed
    assert (tmp_path / "hand_crop.png").is_file() and "stored" not in printed


def test_a_bad_region_is_refused_before_anything_moves_and_nothing_is_written(tmp_path, sim_cell_path, led_copy, capsys):
    before = led_copy.read_text()
    code = main(["calibrate", "crop", "--cell", str(sim_cell_path), "--product", str(led_copy), "--camera", "hand",
                 "--roi", "400,0,100,100", "--write", "--out", str(tmp_path / "p")])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("ihvs calibrate: error: --roi [400, 0, 100, 100] refused: ")
    assert "x+w <= 424" in err and "Traceback" not in err
    assert led_copy.read_text() == before and not (tmp_path / "p").exists()


def test_check_reports_scale_and_rotation(sim_cell_path, product_path, capsys):
    code = main(["calibrate", "check", "--cell", str(sim_cell_path), "--camera", "hand", "--product", str(product_path("led_package"))])
    printed = capsys.readouterr().out
    assert code == 0
    assert "scale at the working distance: 1.59" in printed and "mm/px (from robot X and Y)" in printed
    # an aligned camera measures a rotation of a few thousandths of a degree, of either sign
    assert re.search(r"rotation about the viewing axis: [+-]0\.0\d deg", printed) and "needed for led_package (+-5 mm of play)" in printed
    assert "warning" not in printed


def test_the_operator_is_told_what_to_set_up_and_must_confirm():
    said, asked = [], []
    stager = OperatorStager(ask=lambda prompt: asked.append(prompt) or "", say=said.append)
    stager.prepare(Scene(2, held=True, offset_mm=-10))
    stager.prepare(Scene(2, held=True, offset_mm=-10))  # the same scene again: no new prompt
    assert said == ["Set up the cell: 2 products in the box (slots 0..1); one more product held with the pads 10 mm "
                    "toward robot -Y from its centre. Keep clear of the arm: it moves on its own next."]
    assert len(asked) == 1

    def no_terminal(prompt):
        raise EOFError

    with pytest.raises(ConfigError, match="needs an operator at the terminal"):
        OperatorStager(ask=no_terminal, say=said.append).prepare(Scene(1, held=False))
