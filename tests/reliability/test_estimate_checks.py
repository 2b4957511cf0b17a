"""The loop and the one-shot move believe only plausible estimates, and only frames that are on
time: anything else stops the arm before it acts."""

from __future__ import annotations

import numpy as np
import pytest

from ihvs.control import Goal, TrustRegion, _Latency, move_by_estimate, read_goal, servo
from ihvs.drivers.base import Frame
from ihvs.errors import ControlError

REGION = TrustRegion(position_m=np.array([0.02, 0.03]), goal_m=np.array([0.004, 0.016]))


class Scripted:
    """Returns the scripted positions in turn (the last one forever) and a fixed goal."""

    method = "scripted"

    def __init__(self, positions, goal=(0.0, 0.0), goal_std=(1e-4, 1e-4), region=REGION):
        self.positions, self.goal_m, self.goal_std, self.trust_region = [np.array(p) for p in positions], np.array(goal), goal_std, region
        self.calls = 0

    def hand_position(self, image64):
        self.calls += 1
        return self.positions[min(self.calls, len(self.positions)) - 1], np.full(2, 1e-4)

    def goal(self, inhand64):
        return Goal(self.goal_m, np.array(self.goal_std))


@pytest.fixture
def held(make_cell, sim_cell_config, led_config):
    cell = make_cell(sim_cell_config, led_config)
    cell.connect()
    cell.gripper.activate()
    return cell


def _spy_motion(cell):
    sent = []
    speed, move = cell.arm.speed_l, cell.arm.move_l
    cell.arm.speed_l = lambda *a, **k: sent.append("speed_l") or speed(*a, **k)
    cell.arm.move_l = lambda *a, **k: sent.append("move_l") or move(*a, **k)
    return sent


def test_a_goal_outside_the_trained_region_moves_nothing(held, sim_cell_config, led_config):
    sent = _spy_motion(held)
    with pytest.raises(ControlError, match=r"goal \[0.0, 40.0\] mm lies outside the region the model was trained on"):
        servo(held, led_config, Scripted([(0.0, 0.0)]), np.array([0.0, 0.04]), sim_cell_config.control)
    assert sent == [] and held.simulation.held_product() is not None


def test_a_position_leaving_the_trained_region_mid_servo_stops_the_arm(held, sim_cell_config, led_config):
    estimator = Scripted([(-0.005, 0.0), (-0.004, 0.0), (0.05, 0.0)])
    sent = _spy_motion(held)
    with pytest.raises(ControlError, match="position .* outside the region"):
        servo(held, led_config, estimator, np.zeros(2), sim_cell_config.control)
    assert sent == ["speed_l", "speed_l"], "nothing is sent on the wild estimate"
    world = held.simulation
    assert not world.controller.target.any()
    world.advance_to(world.time + 0.05)
    assert np.linalg.norm(world.tcp_velocity()[:3]) < 1e-3


def test_a_displacement_beyond_any_model_is_refused_without_a_trust_region(held, sim_cell_config, led_config):
    estimator = Scripted([(-0.15, 0.0)], region=None)
    sent = _spy_motion(held)
    with pytest.raises(ControlError, match="150 mm away, more than the 100 mm"):
        servo(held, led_config, estimator, np.zeros(2), sim_cell_config.control)
    assert sent == []


@pytest.mark.parametrize("position, message", [((np.nan, 0.0), "finite"), ((0.0, 0.2), "outside the region")])
def test_the_one_shot_move_is_never_made_on_a_broken_estimate(held, sim_cell_config, led_config, position, message):
    sent = _spy_motion(held)
    start = held.arm.tcp_pose()
    with pytest.raises(ControlError, match=message):
        move_by_estimate(held, led_config, Scripted([position]), np.zeros(2), sim_cell_config.control)
    assert "move_l" not in sent and np.allclose(held.arm.tcp_pose()[:3], start[:3], atol=1e-4)


def test_a_goal_with_a_non_finite_std_is_refused(held, sim_cell_config, led_config):
    with pytest.raises(ControlError, match="std of the goal"):
        read_goal(held, led_config, Scripted([(0, 0)], goal_std=(np.nan, 1e-4)), sim_cell_config.control)


def _frame(number, stamp):
    return Frame(np.zeros((2, 2, 3), np.uint8), stamp, number, "S")


def test_lateness_is_measured_against_the_cameras_own_best_latency():
    latency = _Latency()
    # The camera's clock runs 1000 s ahead of ours: only changes of the offset count.
    assert latency.excess(10.010, _frame(1, 1010.0)) == pytest.approx(0.0)
    assert latency.excess(10.505, _frame(16, 1010.5)) == pytest.approx(0.0)  # a better latency lowers the baseline
    assert latency.excess(11.305, _frame(31, 1011.0)) == pytest.approx(0.3, abs=1e-3)  # 300 ms late
    assert latency.excess(11.505, _frame(46, 1011.5)) == pytest.approx(0.0, abs=1e-3)  # and the late one did not become the norm
    # Clock drift of 50 ppm over an hour is absorbed, not reported as lateness.
    assert latency.excess(11.505 + 3600 + 0.18, _frame(108046, 1011.5 + 3600)) < 0.02
    # A reopened camera numbers its frames from zero again: the baseline starts anew.
    assert latency.excess(4000.0, _frame(3, 5.0)) == pytest.approx(0.0)
