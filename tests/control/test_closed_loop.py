"""Closed loops in the simulated cell: a small model trained here, packing, and the physics judge."""

from __future__ import annotations

import numpy as np
import pytest

from ihvs.config import pose
from ihvs.control import camera_crop, servo
from ihvs.packing import PackSettings, next_start, pack_sequence

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def small_model(small_ihvs_model):
    from ihvs.model import IhvsModel

    return IhvsModel.load(small_ihvs_model)


def goal_latent(cell, product, model):
    """Mean of q(x | I_g): the hand image where the TCP is now, at the true place pose."""
    camera = cell.cameras["hand"]
    x, _ = model.encode_hand(camera_crop(product, "hand", camera).apply(camera.read().image))
    return x


@pytest.mark.parametrize("offset_mm", [(6.0, -5.0), (-8.0, 7.0)])
def test_the_loop_converges_from_a_known_offset_with_a_trained_model(
    make_cell, sim_cell_config, led_config, small_model, goal_image_estimator, offset_mm
):
    cell = make_cell(sim_cell_config, led_config)
    cell.connect()
    cell.gripper.activate()
    cell.simulation.reset_scene(filled=1, held=True, held_offset_mm=4.0)
    goal_xy = cell.arm.tcp_pose()[:2].copy()
    estimator = goal_image_estimator(small_model, goal_latent(cell, led_config, small_model))
    cell.arm.move_l(pose(goal_xy + np.array(offset_mm) / 1000.0, led_config.servo_z_m))
    start_error = np.linalg.norm(cell.arm.tcp_pose()[:2] - goal_xy)

    result = servo(cell, led_config, estimator, estimator.goal_m, sim_cell_config.control)

    final_error = np.linalg.norm(cell.arm.tcp_pose()[:2] - goal_xy)
    assert result.converged, f"no convergence in {result.ticks} ticks; last estimate {result.error_m}"
    assert final_error < 1.5e-3 < start_error
    assert all(abs(v) <= 0.01 + 1e-12 for record in result.log for v in record.sent[:2])
    assert not cell.simulation.controller.target.any()


def test_two_stages_pack_with_the_step_rule_and_the_physics_accepts_them(
    make_cell, sim_cell_config, led_config, small_model, goal_image_estimator
):
    cell = make_cell(sim_cell_config, led_config)
    cell.connect()
    world = cell.simulation
    cell.gripper.activate()
    world.reset_scene(filled=1, held=True, held_offset_mm=0.0)  # supply picks are centred: I_g of offset 0
    estimator = goal_image_estimator(small_model, goal_latent(cell, led_config, small_model))
    world.reset_scene(filled=1)
    starts = []
    results = pack_sequence(cell, led_config, estimator, sim_cell_config.control, PackSettings(stages=2),
                            on_stage=lambda r: starts.append(r.positioning.start_xy) or True)
    assert [r.slot for r in results] == [1, 2]
    assert np.allclose(starts[1], [results[0].positioning.final_xy[0] + led_config.pitch_m, led_config.box.slot0_xy_m[1]])
    for r in results:
        placement = world.placement(next(i for i in range(5) if np.linalg.norm(world.product_pose(i)[0][:2] - world.slot_xy(r.slot)) < 0.02), r.slot)
        assert max(abs(e) for e in placement.error_xy_mm) < led_config.box.clearance_mm / 2
        assert placement.touching == () and placement.tilt_deg < 2.0


def test_next_start_rules(product_path):
    from ihvs.config import load_product

    product = load_product(product_path("cable_package"))
    p_t = np.array([-0.1, 0.305])  # placed with the product hanging 5 mm off centre
    assert np.allclose(next_start("step", p_t, product), [-0.1 + 0.084, product.box.slot0_xy_m[1]])
    assert np.allclose(next_start("literal", p_t, product), p_t)


def test_packing_refuses_more_stages_than_the_box_has_slots(led_config):
    from ihvs.errors import ConfigError

    with pytest.raises(ConfigError, match="at most 4 stages"):
        PackSettings(stages=5).check(led_config)


def test_a_perfect_estimate_packs_and_positions_within_the_tolerance(oracle_eval, sim_cell_config, product_config):
    report = oracle_eval(product_config, (0.0, 0.0))
    assert report["positioning_mm"]["mean"] < sim_cell_config.control.tolerance_mm
    assert report["sequential"]["success_rate_by_stage"] == [1.0, 1.0]


def test_the_judge_fails_a_product_placed_outside_its_clearance(oracle_eval, product_path):
    from ihvs.config import load_product

    # 3 mm along X: inside the LED's +-5 mm play, outside the Cable's +-2 mm.
    led = oracle_eval(load_product(product_path("led_package")), (3.0, 0.0), trials=1)
    cable = oracle_eval(load_product(product_path("cable_package")), (3.0, 0.0), trials=1)
    assert led["positioning_mm"]["errors"][0] == pytest.approx(3.0, abs=0.4)
    assert led["sequential"]["success_rate_by_stage"] == [1.0, 1.0]
    assert cable["sequential"]["success_rate_by_stage"] == [0.0, 0.0]
    failure = cable["sequential"]["results"][0]["failure"]
    assert failure["stage"] == 1 and failure["reason"]


@pytest.mark.parametrize("spec, error", [("camera_freeze:hand@reads=3", "StaleFrameError"), ("protective_stop@commands=2", "ProtectiveStopError")])
def test_injected_faults_fail_the_trial_with_the_arm_stopped_and_the_product_held(oracle_eval, led_config, spec, error):
    report = oracle_eval(led_config, (0.0, 0.0), trials=2, sequences=1, stages=1, faults=spec)
    for trial in report["positioning_mm"]["trials"]:
        assert trial["fault"].startswith(error) and trial["injected"]
        assert trial["arm_stopped"] and trial["product_held"]
    failure = report["sequential"]["results"][0]["failure"]
    assert failure["reason"].startswith(error) and failure["arm_stopped"] and failure["product_held"]
    assert report["sequential"]["success_rate_by_stage"] == [0.0]
