"""The camera-to-robot check recovers a simulated camera's mounting rotation and its scale, moves
the arm only inside the workspace, and leaves it stopped where it started."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ihvs.calibration.camera_check import AxisMotion, CameraCheck, assess, check_view, measure
from ihvs.calibration.scenes import SimStager, go_to
from ihvs.drivers.base import FrameTimeoutError
from ihvs.errors import ConfigError


def _with_roll(cell_config, role: str, roll_deg: float):
    sim = cell_config.sim_world
    key = f"{role}_camera"
    tool = sim.tool.model_copy(update={key: getattr(sim.tool, key).model_copy(update={"roll_deg": roll_deg})})
    return cell_config.model_copy(update={"sim": sim.model_copy(update={"tool": tool})})


def _open_at_check_view(make_cell, cell_config, product, role):
    cell = make_cell(cell_config, product)
    cell.connect()
    scene, target = check_view(product, role)
    SimStager(cell.simulation).prepare(scene)
    go_to(cell.arm, target)
    return cell


def _hand_px_per_mm(cell_config, product) -> float:
    """What the sim geometry implies at the previous product's top, seen from the hand camera."""
    mount = cell_config.sim_world.tool.hand_camera
    focal_px = cell_config.cameras.hand.height / 2 / math.tan(math.radians(mount.fovy_deg) / 2)
    depth_mm = product.servo_z_m * 1000 + mount.pos_mm[2] - (product.floor_z_m * 1000 + product.size.height_mm)
    return focal_px / depth_mm


@pytest.mark.parametrize("product_name, roll_deg", [("led_package", 7.0), ("cable_package", -4.0), ("led_package", 0.0)])
def test_the_hand_camera_rotation_and_scale_are_recovered(sim_cell_config, product_path, make_cell, product_name, roll_deg):
    from ihvs.config import load_product

    product = load_product(product_path(product_name))
    cell = _open_at_check_view(make_cell, _with_roll(sim_cell_config, "hand", roll_deg), product, "hand")
    start = cell.arm.tcp_pose()
    check = measure(cell, "hand")
    assert check.in_plane == ["X", "Y"]
    assert check.rotation_deg == pytest.approx(roll_deg, abs=0.4)
    assert check.px_per_mm == pytest.approx(_hand_px_per_mm(sim_cell_config, product), rel=0.015)
    assert np.linalg.norm(cell.arm.tcp_pose()[:3] - start[:3]) < 3e-4  # back where it started
    assert not cell.simulation.controller.moving
    lines, warnings = assess(check, product, None)
    rotated = [w for w in warnings if "mounted rotated" in w]
    assert bool(rotated) == (abs(roll_deg) > 2.0)
    if rotated:
        turn = -check.rotation_deg
        assert f"rotated by {check.rotation_deg:+.1f} deg" in rotated[0] and f"turn it by {turn:+.1f} deg" in rotated[0]
    assert not [w for w in warnings if "coarser than" in w]  # the sim hand camera resolves enough


def test_the_inhand_camera_rotation_is_recovered_from_the_axis_across_its_view(sim_cell_config, led_config, make_cell):
    cell = _open_at_check_view(make_cell, _with_roll(sim_cell_config, "inhand", 6.0), led_config, "inhand")
    check = measure(cell, "inhand")
    assert check.in_plane == ["Y"]  # it looks along robot X: that axis zooms, it does not shift
    assert check.rotation_deg == pytest.approx(6.0, abs=0.4)
    assert check.px_per_mm > 2.0  # the product's face is close: finer than the hand camera


def test_a_step_outside_the_workspace_is_refused_before_the_arm_moves(sim_cell_config, led_config, make_cell):
    cell = make_cell(sim_cell_config, led_config)
    cell.connect()
    top = cell.config.arm.limits.workspace.max_m
    edge = np.array([top[0] - 0.002, 0.30, 0.15, math.pi, 0.0, 0.0])
    go_to(cell.arm, edge)
    before = cell.arm.tcp_pose()
    with pytest.raises(ConfigError, match="leaves the arm's workspace: jog the arm further inside"):
        measure(cell, "hand", step_mm=4.0)
    assert np.allclose(cell.arm.tcp_pose(), before, atol=1e-6)
    with pytest.raises(ConfigError, match="use 0.5 to 5 mm"):
        measure(cell, "hand", step_mm=8.0)


def test_an_error_during_the_steps_stops_the_arm(sim_cell_config, led_config, make_cell, monkeypatch):
    cell = _open_at_check_view(make_cell, sim_cell_config, led_config, "hand")
    camera, arm = cell.cameras["hand"], cell.arm
    reads, stops = [0], []
    real_read, real_stop = camera.read, arm.stop

    def failing_read(timeout_s=1.0):
        reads[0] += 1
        if reads[0] == 5:
            raise FrameTimeoutError("hand camera: no frame within 0.50 s", "hand camera")
        return real_read(timeout_s)

    monkeypatch.setattr(camera, "read", failing_read)
    monkeypatch.setattr(arm, "stop", lambda: (stops.append(True), real_stop()))
    with pytest.raises(FrameTimeoutError):
        measure(cell, "hand")
    assert stops and not cell.simulation.controller.moving


def _check(px_per_mm: float, role: str = "hand") -> CameraCheck:
    axes = {"X": AxisMotion("X", np.array([-px_per_mm, 0.0])), "Y": AxisMotion("Y", np.array([0.0, px_per_mm]))}
    return CameraCheck(role, axes, 4.0)


def test_a_camera_too_far_for_the_tight_package_is_warned_with_what_it_needs(product_path):
    from ihvs.config import load_product

    cable = load_product(product_path("cable_package"))
    lines, warnings = assess(_check(0.8), cable, None)  # 1.25 mm/px
    assert any("needed for cable_package (+-2 mm of play): at most 1.00 mm per model-input pixel" in line for line in lines)
    assert any("resolves 1.25 mm/px, coarser than the 1.00 mm/px" in w and "mount it closer" in w for w in warnings)
    led = load_product(product_path("led_package"))
    assert not assess(_check(0.8), led, None)[1]  # +-5 mm of play: 2.5 mm/px would do
    lines, _ = assess(_check(0.8), None, None)
    assert any("the tight Cable package (+-2 mm of play)" in line for line in lines)


def test_a_hand_crop_too_large_for_the_needed_resolution_is_warned(product_path):
    from ihvs.config import load_product
    from ihvs.crop import Crop

    cable = load_product(product_path("cable_package"))
    lines, warnings = assess(_check(1.6), cable, Crop(150, 48, 100, 144))  # 144 px -> 1.41 mm per input px
    assert any("with crop [150, 48, 100, 144]: 1.41 mm per model-input pixel" in line for line in lines)
    assert any("shrink its larger side to at most 102 px" in w for w in warnings)
    assert not assess(_check(1.6), cable, Crop(150, 72, 100, 96))[1]
    assert not assess(_check(1.6, "inhand"), cable, Crop(0, 0, 424, 240))[1]  # the face is read as a whole
