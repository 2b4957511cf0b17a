"""What the fault injector adds for the reliability work: model faults, move counting, delays after
an event, faults that last a given number of reads, the watchdog of a silent arm, and switching
faults on from the cell config."""

from __future__ import annotations

import numpy as np
import pytest

from ihvs.control import Goal
from ihvs.drivers.base import StaleFrameError
from ihvs.errors import ConfigError
from ihvs.model_faults import HUGE_M, FaultyEstimator, with_model_faults
from ihvs.sim.faults import Fault, FaultInjector, parse_faults


def test_new_spec_settings_parse_and_print_back():
    specs = ["model_nan@reads=3", "model_huge", "vacuum_loss@moves=3@s=1.5", "camera_late:hand@reads=2@for=1", "connection_lost@commands=2@s=0.2"]
    faults = parse_faults(",".join(specs))
    assert [f.spec for f in faults] == specs
    assert faults[2].after_moves == 3 and faults[2].after_s == 1.5 and faults[3].count == 1
    assert parse_faults(",".join(f.spec for f in faults)) == faults


@pytest.mark.parametrize("spec, message", [
    ("vacuum_loss@for=2", "cannot last for a number of reads"),
    ("model_nan:hand", "does not act on a camera"),
    ("protective_stop@reads=2", "cannot count camera reads"),
    ("camera_dead:hand@reads=1@moves=2", "one event trigger"),
    ("vacuum_loss@s=1@s=2", "each once"),
])
def test_bad_new_specs_say_why(spec, message):
    with pytest.raises(ConfigError, match=message):
        parse_faults(spec)


def test_a_delay_counts_from_the_event_and_a_one_shot_fires_once():
    injector = FaultInjector([Fault(kind="vacuum_loss", after_moves=1, after_s=0.5)])
    injector.move_started(0.0)
    assert injector.timed_faults(1.0) == []  # one move: the event has not happened
    injector.move_started(2.0)
    assert injector.timed_faults(2.4) == []
    assert injector.timed_faults(2.5) == ["vacuum_loss"]
    assert injector.timed_faults(3.0) == [] and [i.time_s for i in injector.injections] == [2.5]


def test_a_camera_fault_lasts_for_its_count_of_reads():
    injector = FaultInjector(parse_faults("camera_freeze:hand@reads=1@for=2"))
    seen = [injector.camera_fault("hand", 0.1 * k) is not None for k in range(6)]
    assert seen == [False, True, True, False, False, False]
    injector.arm(1.0)  # re-armed: counts again from here
    assert [injector.camera_fault("hand", 1.0) is not None for _ in range(3)] == [False, True, True]


def test_a_freeze_before_the_first_frame_waits_for_one_to_repeat():
    injector = FaultInjector(parse_faults("camera_freeze:inhand"))
    assert injector.camera_fault("inhand", 0.0, has_frame=False) is None and injector.injections == []
    assert injector.camera_fault("inhand", 0.1).kind == "camera_freeze"
    assert [i.time_s for i in injector.injections] == [0.1]


class _Fixed:
    method = "fixed"
    trust_region = "kept"

    def hand_position(self, image64):
        return np.array([0.002, -0.001]), np.full(2, 1e-4)

    def goal(self, inhand64):
        return Goal(np.array([0.0, 0.004]), np.full(2, 1e-4))


class _World:
    def __init__(self, spec):
        self.faults, self.time = FaultInjector(parse_faults(spec)), 0.0


def test_model_faults_corrupt_the_estimate_from_the_given_read_on():
    nan = FaultyEstimator(_Fixed(), _World("model_nan@reads=2"))
    assert np.all(np.isfinite(nan.goal(None).mean_m))
    assert np.all(np.isfinite(nan.hand_position(None)[0]))
    assert np.all(np.isnan(nan.hand_position(None)[0])) and np.all(np.isnan(nan.goal(None).mean_m))
    huge = FaultyEstimator(_Fixed(), _World("model_huge@reads=0@for=1"))
    x, _ = huge.hand_position(None)
    assert x.tolist() == [HUGE_M, -HUGE_M]
    assert huge.hand_position(None)[0].tolist() == [0.002, -0.001]  # lasted one read
    assert huge.method == "fixed" and huge.trust_region == "kept"  # the rest passes through


def test_a_silent_arm_is_stopped_by_the_controllers_watchdog(sim_cell_config, led_config, make_cell):
    cell = make_cell(sim_cell_config, led_config)
    cell.connect()
    world = cell.simulation
    world.faults.arm(world.time, parse_faults("connection_lost@s=0.3"))
    cell.arm.speed_l([0.01, 0, 0, 0, 0, 0])
    start = world.time
    world.advance_to(start + 0.35)
    assert world.controller.moving, "the watchdog waits its period"
    world.advance_to(start + 0.45)
    assert not world.controller.moving and np.linalg.norm(world.tcp_velocity()[:3]) < 1e-3
    assert world.faults.injections[-1].kind == "connection_lost"


def test_faults_from_the_cell_config_reach_the_cameras_and_the_model(sim_cell_config, led_config, make_cell):
    faults = parse_faults("camera_freeze:hand@reads=1,model_nan@reads=0")
    config = sim_cell_config.model_copy(update={"sim": sim_cell_config.sim_world.model_copy(update={"faults": faults})})
    cell = make_cell(config, led_config)
    cell.connect()
    camera = cell.cameras["hand"]
    camera.read()
    with pytest.raises(StaleFrameError):
        camera.read()
    estimator = with_model_faults(_Fixed(), cell)
    assert np.all(np.isnan(estimator.hand_position(None)[0]))
    assert with_model_faults(estimator, cell) is estimator
