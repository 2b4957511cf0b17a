"""In the simulated cell: every way out of the loop leaves the arm stopped and the product held."""

from __future__ import annotations

import numpy as np
import pytest

from ihvs.control import Goal, servo
from ihvs.drivers.base import Frame, StaleFrameError
from ihvs.packing import PackSettings, pack_stage


class DrivingEstimator:
    """Always 5 mm short of the goal along +X, so the arm is moving when something fails."""

    method = "test"

    def __init__(self, fail_at: int | None = None, error: BaseException | None = None):
        self.calls, self.fail_at, self.error = 0, fail_at, error

    def hand_position(self, image64):
        self.calls += 1
        if self.calls == self.fail_at:
            raise self.error
        return np.zeros(2), np.full(2, 1e-4)

    def goal(self, inhand64):
        return Goal(np.array([0.005, 0.0]), np.full(2, 1e-4))


@pytest.fixture
def held_cell(make_cell, sim_cell_config, led_config):
    """A connected sim cell in its default scene: the next product held above slot 1."""
    cell = make_cell(sim_cell_config, led_config)
    cell.connect()
    cell.gripper.activate()
    assert cell.simulation.held_product() is not None
    return cell


def assert_stopped_and_holding(cell):
    world = cell.simulation
    assert not world.controller.target.any(), "the last command still stands"
    world.advance_to(world.time + 0.1)  # the stop's ramp (10 m/s^2) is over well within this
    assert np.linalg.norm(world.tcp_velocity()[:3]) < 1e-4
    assert world.held_product() is not None and cell.gripper.status().object_detected


def _moving(cell) -> bool:
    return bool(cell.simulation.controller.target.any())


def test_an_exception_stops_the_arm_and_keeps_the_product(held_cell, sim_cell_config, led_config):
    estimator = DrivingEstimator(fail_at=4, error=RuntimeError("inference failed"))
    original = held_cell.arm.speed_l
    seen_moving = []

    def spy(velocity, acceleration=None):
        command = original(velocity, acceleration)
        seen_moving.append(_moving(held_cell))
        return command

    held_cell.arm.speed_l = spy
    with pytest.raises(RuntimeError, match="inference failed"):
        servo(held_cell, led_config, estimator, estimator.goal(None).mean_m, sim_cell_config.control)
    assert seen_moving == [True, True, True]
    assert_stopped_and_holding(held_cell)


def test_ctrl_c_stops_the_arm_and_keeps_the_product(held_cell, sim_cell_config, led_config):
    estimator = DrivingEstimator(fail_at=3, error=KeyboardInterrupt())
    with pytest.raises(KeyboardInterrupt):
        servo(held_cell, led_config, estimator, estimator.goal(None).mean_m, sim_cell_config.control)
    assert_stopped_and_holding(held_cell)


def test_a_frozen_camera_stops_the_arm_and_keeps_the_product(held_cell, sim_cell_config, led_config):
    camera = held_cell.cameras["hand"]
    fresh = camera._read
    reads = []

    def frozen(timeout_s):
        frame = fresh(timeout_s)
        reads.append(frame)
        # From the fourth read on, the driver hands out the third frame again.
        return frame if len(reads) <= 3 else Frame(reads[2].image, reads[2].timestamp_s, reads[2].frame_number, frame.serial)

    camera._read = frozen
    estimator = DrivingEstimator()
    with pytest.raises(StaleFrameError):
        servo(held_cell, led_config, estimator, estimator.goal(None).mean_m, sim_cell_config.control)
    assert estimator.calls == 3
    assert_stopped_and_holding(held_cell)


def test_a_product_lost_while_servoing_aborts_the_stage_without_releasing(make_cell, sim_cell_config, led_config):
    cell = make_cell(sim_cell_config, led_config)
    cell.connect()
    world = cell.simulation
    world.reset_scene(filled=1)  # the next product waits at the supply, as 'ihvs pack' starts
    cell.gripper.activate()
    releases = []
    real_release = cell.gripper.release
    cell.gripper.release = lambda active=False: releases.append(active) or real_release(active)

    class Dropping(DrivingEstimator):
        def hand_position(self, image64):
            if self.calls == 2:
                world.vacuum.drop()  # a leak: the product falls while suction stays on
            return super().hand_position(image64)

    from ihvs.drivers.base import ObjectLostError

    with pytest.raises(ObjectLostError):
        pack_stage(cell, led_config, Dropping(), sim_cell_config.control, PackSettings(stages=1), 1, led_config.slot_xy(1))
    assert releases == []
    assert not world.controller.target.any()
