"""Config validation: the bundled files load, and each kind of mistake is refused with a
message naming the file, the key (and line) and what is allowed."""

from __future__ import annotations

import re

import pytest

from ihvs.config import check_cell_product, load_cell, load_product
from ihvs.errors import ConfigError
from ihvs.yamlio import read_yaml, write_yaml


def test_bundled_configs_load_and_fit(sim_cell_path, real_cell_path, product_path, product_names):
    for cell_path in (sim_cell_path, real_cell_path):
        cell = load_cell(cell_path)
        for name in product_names:
            check_cell_product(cell, load_product(product_path(name)))
    assert load_cell(sim_cell_path).is_sim and not load_cell(real_cell_path).is_sim


def _edited(tmp_path, source, edit, name="cell.yaml"):
    document = read_yaml(source)
    edit(document)
    path = tmp_path / name
    write_yaml(path, document)
    return path


def _error(path, loader=load_cell) -> str:
    with pytest.raises(ConfigError) as info:
        loader(path)
    return str(info.value)


def test_unknown_key_names_file_line_key_and_allowed(tmp_path, sim_cell_path):
    path = _edited(tmp_path, sim_cell_path, lambda d: d["arm"]["limits"].insert(1, "max_sped_m_s", 0.02))
    message = _error(path)
    assert str(path) in message
    assert re.search(r"line \d+, arm\.limits\.max_sped_m_s: unknown key; allowed here: .*max_speed_m_s", message)


def test_unknown_key_in_a_device_lists_that_device_type_keys(tmp_path, real_cell_path):
    path = _edited(tmp_path, real_cell_path, lambda d: d["arm"].insert(1, "hots", "10.0.0.1"))
    message = _error(path)
    assert "arm.hots: unknown key" in message and "host" in message and "watchdog_hz" in message


def test_wrong_type_is_named(tmp_path, sim_cell_path):
    path = _edited(tmp_path, sim_cell_path, lambda d: d["cameras"]["hand"].__setitem__("width", "wide"))
    assert "cameras.hand.width: Input should be a valid integer" in _error(path)


def test_unknown_device_type_lists_the_registered_types(tmp_path, sim_cell_path):
    path = _edited(tmp_path, sim_cell_path, lambda d: d["gripper"].__setitem__("type", "schmalz"))
    message = _error(path)
    assert "gripper" in message and "'sim'" in message and "'epick'" in message


def test_speed_beyond_the_ur3e_safe_range_is_refused(tmp_path, sim_cell_path):
    path = _edited(tmp_path, sim_cell_path, lambda d: d["arm"]["limits"].__setitem__("max_speed_m_s", 2.0))
    assert "arm.limits.max_speed_m_s: Input should be less than or equal to 0.25" in _error(path)


def test_acceleration_beyond_the_safe_range_is_refused(tmp_path, sim_cell_path):
    path = _edited(tmp_path, sim_cell_path, lambda d: d["arm"]["limits"].__setitem__("move_acceleration", 9.0))
    assert "arm.limits.move_acceleration" in _error(path)


def test_workspace_beyond_reach_is_refused(tmp_path, sim_cell_path):
    path = _edited(tmp_path, sim_cell_path, lambda d: d["arm"]["limits"]["workspace"].__setitem__("max_m", [0.45, 0.40, 0.3]))
    assert "UR3e reaches 0.5 m" in _error(path)


def test_inverted_workspace_is_refused(tmp_path, sim_cell_path):
    path = _edited(tmp_path, sim_cell_path, lambda d: d["arm"]["limits"]["workspace"].__setitem__("min_m", [0.1, 0.4, 0.03]))
    assert "must be below max_m" in _error(path)


def test_workspace_that_does_not_contain_the_box_is_refused(tmp_path, sim_cell_path, product_path):
    path = _edited(tmp_path, sim_cell_path, lambda d: d["arm"]["limits"]["workspace"].__setitem__("min_m", [0.0, 0.08, 0.03]))
    cell = load_cell(path)
    with pytest.raises(ConfigError, match=r"does not contain slot 0 at servo height"):
        check_cell_product(cell, load_product(product_path("led_package")), str(path), "led_package.yaml")


def test_mixed_sim_and_real_devices_are_refused(tmp_path, sim_cell_path, real_cell_path):
    real = read_yaml(real_cell_path)
    path = _edited(tmp_path, sim_cell_path, lambda d: d.__setitem__("gripper", real["gripper"]))
    assert "a cell is either all sim or all real" in _error(path)


def test_sim_section_on_a_real_cell_is_refused(tmp_path, real_cell_path):
    path = _edited(tmp_path, real_cell_path, lambda d: d.__setitem__("sim", {"seed": 1}))
    assert "only allowed when the devices are type sim" in _error(path)


def test_same_serial_on_both_cameras_is_refused(tmp_path, sim_cell_path):
    path = _edited(tmp_path, sim_cell_path, lambda d: d["cameras"]["inhand"].__setitem__("serial", "SIM-HAND-01"))
    assert "same serial" in _error(path)


def test_unstable_gain_is_refused(tmp_path, sim_cell_path):
    path = _edited(tmp_path, sim_cell_path, lambda d: d["control"].__setitem__("gain_per_s", 4.5))
    assert "overshoots" in _error(path)


def test_crop_outside_the_image_is_refused(tmp_path, product_path):
    path = _edited(
        tmp_path, product_path("led_package"),
        lambda d: d.__setitem__("crops", {"hand": {"SIM-HAND-01@640x480": [500, 100, 300, 120]}}), "product.yaml",
    )
    message = _error(path, load_product)
    assert "crops" in message and "reaches outside the 640x480 image" in message


def test_crop_too_small_or_out_of_aspect_is_refused(tmp_path, product_path):
    small = _edited(tmp_path, product_path("led_package"), lambda d: d.__setitem__("crops", {"inhand": {"S@640x480": [0, 0, 60, 60]}}), "a.yaml")
    assert "smaller than the 64x64 model input" in _error(small, load_product)
    wide = _edited(tmp_path, product_path("led_package"), lambda d: d.__setitem__("crops", {"inhand": {"S@640x480": [0, 0, 600, 70]}}), "b.yaml")
    assert "beyond 4:1" in _error(wide, load_product)


def test_missing_required_key_is_named(tmp_path, product_path):
    path = _edited(tmp_path, product_path("cable_package"), lambda d: d["box"].pop("clearance_mm"), "product.yaml")
    assert "box.clearance_mm: required key is missing" in _error(path, load_product)


def test_missing_empty_and_malformed_files(tmp_path):
    assert "no such config file" in _error(tmp_path / "nope.yaml")
    (tmp_path / "empty.yaml").write_text("")
    assert "the file is empty" in _error(tmp_path / "empty.yaml")
    (tmp_path / "bad.yaml").write_text("arm: [1, 2\n")
    assert "not valid YAML" in _error(tmp_path / "bad.yaml")


def test_missing_crop_names_the_camera_and_the_fix(led_config):
    with pytest.raises(ConfigError, match=r"no hand crop for camera X@640x480 .* 'ihvs calibrate crop"):
        led_config.crop_for("hand", "X", 640, 480)
