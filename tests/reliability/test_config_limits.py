"""Unsafe or unusable settings are refused when the configs are loaded, before anything moves:
the gaps left by tests/foundation/test_config.py."""

from __future__ import annotations

import pytest

from ihvs.cli import main
from ihvs.config import check_cell_product, load_cell, load_product
from ihvs.errors import ConfigError
from ihvs.yamlio import read_yaml, write_yaml


def _edited(tmp_path, source, edit, name="cell.yaml"):
    document = read_yaml(source)
    edit(document)
    write_yaml(tmp_path / name, document)
    return tmp_path / name


def _refused(path, loader=load_cell) -> str:
    with pytest.raises(ConfigError) as info:
        loader(path)
    return str(info.value)


@pytest.mark.parametrize("key, value, message", [
    ("max_acceleration_m_s2", 3.0, "arm.limits.max_acceleration_m_s2: Input should be less than or equal to 1.5"),
    ("max_angular_speed_rad_s", 3.0, "arm.limits.max_angular_speed_rad_s: Input should be less than or equal to 1"),
    ("move_speed", 0.5, "arm.limits.move_speed: Input should be less than or equal to 0.25"),
    ("command_horizon_s", 5.0, "arm.limits.command_horizon_s"),
])
def test_arm_limits_beyond_the_ur3e_safe_range_are_refused(tmp_path, sim_cell_path, key, value, message):
    path = _edited(tmp_path, sim_cell_path, lambda d: d["arm"]["limits"].__setitem__(key, value))
    assert message in _refused(path)


def test_a_workspace_below_the_table_is_refused(tmp_path, real_cell_path):
    path = _edited(tmp_path, real_cell_path, lambda d: d["arm"]["limits"]["workspace"].__setitem__("min_m", [-0.25, 0.08, -0.2]))
    assert "the TCP would go under the table" in _refused(path)


def test_a_workspace_that_misses_the_supply_is_refused(tmp_path, sim_cell_path, product_path):
    path = _edited(tmp_path, sim_cell_path, lambda d: d["arm"]["limits"]["workspace"].__setitem__("max_m", [0.20, 0.36, 0.30]))
    with pytest.raises(ConfigError, match="does not contain the supply pick pose"):
        check_cell_product(load_cell(path), load_product(product_path("led_package")), str(path))


def test_a_servo_faster_than_the_arm_allows_is_refused(tmp_path, sim_cell_path, product_path):
    path = _edited(tmp_path, sim_cell_path, lambda d: d["arm"]["limits"].__setitem__("max_speed_m_s", 0.005))
    with pytest.raises(ConfigError, match="control.max_speed_m_s 0.01 exceeds arm.limits.max_speed_m_s 0.005"):
        check_cell_product(load_cell(path), load_product(product_path("led_package")), str(path))


@pytest.mark.parametrize("edit, message", [
    (lambda c: c.__setitem__("retry", {"frame_rereads": 9}), "control.retry.frame_rereads"),
    (lambda c: c.__setitem__("retry", {"regrip": 1}), "control.retry.regrip: unknown key"),
    (lambda c: c.__setitem__("watch_hz", 1.0), "watch_hz 1.0 is below rate_hz 2"),
    (lambda c: c.__setitem__("max_frame_delay_s", 0.0), "control.max_frame_delay_s"),
    (lambda c: c.__setitem__("max_displacement_mm", 1000), "control.max_displacement_mm"),
])
def test_retry_and_watch_settings_out_of_range_are_refused(tmp_path, sim_cell_path, edit, message):
    path = _edited(tmp_path, sim_cell_path, lambda d: edit(d["control"]))
    assert message in _refused(path)


def test_a_bad_fault_in_the_cell_config_is_refused_at_load(tmp_path, sim_cell_path):
    path = _edited(tmp_path, sim_cell_path, lambda d: d["sim"].__setitem__("faults", [{"kind": "vacuum_loss", "count": 2}]))
    assert "cannot last for a number of reads" in _refused(path)


def _other_mode(d):
    d["cameras"]["hand"].update(width=640, height=480)


def test_a_product_without_a_crop_for_the_configured_camera_mode_is_refused_with_the_fix(tmp_path, sim_cell_path, product_path):
    cell = load_cell(_edited(tmp_path, sim_cell_path, _other_mode))
    product = load_product(product_path("led_package"))
    check_cell_product(cell, product)  # collecting and calibrating need no crop yet
    with pytest.raises(ConfigError, match=r"no hand crop for camera SIM-HAND-01@640x480 .* 'ihvs calibrate crop --camera hand"):
        check_cell_product(cell, product, require_crops=True)


@pytest.mark.parametrize("command", ["eval", "pack"])
def test_pack_and_eval_refuse_it_before_anything_moves(tmp_path, sim_cell_path, product_path, capsys, command):
    cell = _edited(tmp_path, sim_cell_path, _other_mode)
    argv = [command, "--cell", str(cell), "--product", str(product_path("led_package")), "--model", str(tmp_path / "none.safetensors")]
    argv += ["--json", str(tmp_path / "r.json")] if command == "eval" else ["--stages", "1"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "no hand crop for camera SIM-HAND-01@640x480" in err and len(err.strip().splitlines()) == 1
