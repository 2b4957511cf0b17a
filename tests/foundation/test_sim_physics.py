"""The simulated cell's physics: scenes, the emulated Cartesian controller, suction, contacts."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from ihvs.config import pose
from ihvs.drivers.base import GripError, LimitError, ProtectiveStopError


def _warnings(world) -> dict[str, int]:
    return {mujoco.mjtWarning(i).name: int(w.number) for i, w in enumerate(world.data.warning) if w.number}


def test_every_scene_steps_one_second_without_warnings(sim_cell_config, product_config, make_world):
    world = make_world(sim_cell_config, product_config)
    slots = product_config.box.slots
    scenes = [dict(filled=k) for k in range(slots + 1)]
    scenes += [dict(filled=k, held=True, held_offset_mm=d) for k in range(slots) for d in (-10.0, 0.0, 10.0)]
    for scene in scenes:
        world.reset_scene(**scene)
        world.advance_to(world.time + 1.0)
        assert _warnings(world) == {}, scene
        assert not world.controller.protective_stop, scene
        if scene.get("held"):
            assert world.held_product() == scene["filled"], scene
            assert world.suction_offset_mm() == pytest.approx(scene["held_offset_mm"], abs=0.1)
        for k in range(scene["filled"]):  # placed products stay in their slots
            placement = world.placement(k, k)
            assert placement.error_mm < 0.1 and abs(placement.height_above_floor_mm) < 0.5


def test_an_empty_world_steps_too(sim_cell_config, make_world):
    world = make_world(sim_cell_config, None)
    world.advance_to(1.0)
    assert _warnings(world) == {}


@pytest.fixture
def cell(sim_cell_config, led_config, make_cell):
    cell = make_cell(sim_cell_config, led_config)
    cell.connect()
    return cell


def test_speed_command_reaches_the_commanded_velocity_and_holds(cell):
    world = cell.simulation
    want = np.array([0.008, -0.006, 0.0, 0, 0, 0])
    sent = cell.arm.speed_l(want)
    assert np.allclose(sent.velocity, want)
    cell.clock.sleep_until(cell.clock.now() + 0.3)
    start, t0 = world.tcp_pose()[:3], world.time
    cell.clock.sleep_until(t0 + 0.5)  # speedL semantics: the command holds without repeating it
    measured = (world.tcp_pose()[:3] - start) / (world.time - t0)
    assert np.allclose(measured, want[:3], atol=2e-4)


def test_acceleration_limit_shapes_the_ramp(cell):
    world = cell.simulation
    acceleration = cell.arm.limits.max_acceleration_m_s2
    cell.arm.speed_l([0.02, 0, 0, 0, 0, 0], acceleration=10.0)  # asks for more than allowed
    speeds, times = [], []
    for _ in range(60):
        world.step()
        speeds.append(world.controller.velocity[0])
        times.append(world.time)
    speeds = np.array(speeds)
    assert np.all(np.diff(speeds) <= acceleration * world.dt * 1.001)
    ramp_end = times[int(np.argmax(speeds >= 0.02))] - times[0]
    assert ramp_end == pytest.approx(0.02 / acceleration, abs=0.005)
    # and the TCP itself follows the ramp
    assert world.tcp_velocity()[0] == pytest.approx(0.02, abs=1e-3)


def test_stop_halts_the_arm_and_it_stays(cell):
    world = cell.simulation
    cell.arm.speed_l([0.01, 0.01, 0, 0, 0, 0])
    cell.clock.sleep_until(cell.clock.now() + 0.5)
    cell.arm.stop()
    cell.clock.sleep_until(cell.clock.now() + 0.05)
    assert np.linalg.norm(world.tcp_velocity()[:3]) < 1e-3
    here = world.tcp_pose()[:3]
    cell.clock.sleep_until(cell.clock.now() + 1.0)
    assert np.linalg.norm(world.tcp_pose()[:3] - here) < 5e-5


def test_speed_command_stops_at_the_workspace_box(cell):
    limits = cell.arm.limits
    top = limits.workspace.max_m[2]
    cell.arm.move_l(pose(cell.arm.tcp_pose()[:2], top - 0.005))
    for _ in range(6):  # keep asking to go up; each command is clipped, the monitor stops it
        sent = cell.arm.speed_l([0, 0, 0.03, 0, 0, 0])
        cell.clock.sleep_until(cell.clock.now() + 0.5)
    assert "workspace" in sent.clipped_by
    assert cell.arm.tcp_pose()[2] <= top + 0.001


def test_move_outside_the_workspace_is_refused_before_moving(cell):
    before = cell.arm.tcp_pose()
    with pytest.raises(LimitError):
        cell.arm.move_l(pose((0.0, 0.3), 0.0))
    assert np.allclose(cell.arm.tcp_pose(), before, atol=1e-6)


def _pick_from_slot(cell, product, slot: int, offset_m: float = 0.0):
    xy = product.slot_xy(slot) + (0.0, offset_m)
    cell.gripper.activate()
    cell.arm.move_l(pose(xy, product.servo_z_m))
    cell.arm.move_l(pose(xy, product.box_pick_z_m))
    return xy, cell.gripper.grip()


def test_vacuum_picks_holds_and_drops(cell, led_config):
    world = cell.simulation
    world.reset_scene(filled=2)
    xy, status = _pick_from_slot(cell, led_config, 1, 0.006)
    assert status.object_detected and status.pressure_kpa < -50
    assert world.suction_offset_mm() == pytest.approx(6.0, abs=0.3)
    z0 = world.product_pose(1)[0][2]
    cell.arm.move_l(pose(xy, led_config.servo_z_m + 0.03))
    cell.clock.sleep_until(cell.clock.now() + 2.0)
    lifted = world.product_pose(1)[0][2] - z0
    assert lifted == pytest.approx(led_config.servo_z_m + 0.03 - led_config.box_pick_z_m, abs=0.001)
    assert cell.gripper.require_object().object_detected
    cell.arm.move_l(pose(xy, led_config.place_z_m))
    status = cell.gripper.release()
    assert not status.object_detected and world.held_product() is None
    cell.arm.move_l(pose(xy, led_config.servo_z_m))
    cell.clock.sleep_until(cell.clock.now() + 0.5)
    placement = world.placement(1, 1)
    assert placement.error_mm < 0.5 and abs(placement.height_above_floor_mm) < 0.5 and placement.touching == ()


def test_suction_without_touching_a_product_holds_nothing(cell, led_config):
    world = cell.simulation
    world.reset_scene(filled=1)
    cell.gripper.activate()
    cell.arm.move_l(pose(led_config.slot_xy(2), led_config.servo_z_m))  # above an empty slot
    with pytest.raises(GripError, match="no object detected"):
        cell.gripper.grip()
    assert not cell.gripper.status().object_detected and world.held_product() is None


def test_lowering_onto_a_neighbour_is_blocked_by_contact(cell, led_config):
    world = cell.simulation
    world.reset_scene(filled=1, held=True)
    # 25 mm towards the product in slot 0: 15 mm of overlap, three times the play it has.
    xy = led_config.slot_xy(1) - (0.025, 0.0)
    cell.arm.move_l(pose(xy, led_config.servo_z_m))
    with pytest.raises(ProtectiveStopError):
        cell.arm.move_l(pose(xy, led_config.place_z_m))
    assert world.held_product() == 1  # still in the hand, never released over the wrong place
    placed = world.placement(1, 1)
    assert placed.height_above_floor_mm > 5.0
    with pytest.raises(ProtectiveStopError):
        cell.arm.speed_l([0.01, 0, 0, 0, 0, 0])


def test_lowering_into_the_free_slot_is_not_blocked(cell, led_config):
    world = cell.simulation
    world.reset_scene(filled=3, held=True, held_offset_mm=-4.0)
    xy = led_config.slot_xy(3) + (0.003, -0.004)  # 3 mm off in X: inside the 5 mm of play
    cell.arm.move_l(pose(xy, led_config.servo_z_m))
    cell.arm.move_l(pose(xy, led_config.place_z_m))
    cell.gripper.activate()
    cell.gripper.release()
    cell.clock.sleep_until(cell.clock.now() + 0.5)
    placement = world.placement(3, 3)
    assert placement.error_xy_mm[0] == pytest.approx(3.0, abs=0.3)
    assert abs(placement.height_above_floor_mm) < 0.5


def test_the_supply_is_refilled_after_a_pick(cell, led_config):
    world = cell.simulation
    world.reset_scene(filled=1)
    supply = np.array(led_config.supply.xy_m)
    first = [i for i in range(5) if np.linalg.norm(world.product_pose(i)[0][:2] - supply) < 0.01]
    assert first == [1]
    cell.gripper.activate()
    cell.arm.move_l(pose(supply, led_config.supply_pick_z_m + 0.03))
    cell.arm.move_l(pose(supply, led_config.supply_pick_z_m))
    cell.gripper.grip()
    cell.arm.move_l(pose(supply, led_config.servo_z_m + 0.05))
    cell.arm.move_l(pose(led_config.slot_xy(1), led_config.servo_z_m + 0.05))
    cell.clock.sleep_until(cell.clock.now() + 0.5)
    waiting = [i for i in range(5) if np.linalg.norm(world.product_pose(i)[0][:2] - supply) < 0.01]
    assert waiting == [2] and world.held_product() == 1
