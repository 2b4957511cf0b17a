"""Faults injected into the simulated devices behave as the real failures do."""

from __future__ import annotations

import numpy as np
import pytest

from ihvs.config import pose
from ihvs.drivers.base import ConnectionLostError, FrameTimeoutError, ObjectLostError, ProtectiveStopError, StaleFrameError
from ihvs.errors import ConfigError
from ihvs.sim.faults import Fault, parse_faults


def test_spec_strings_parse_and_bad_ones_say_why():
    faults = parse_faults("camera_freeze:hand@reads=5, vacuum_loss@s=2.5,protective_stop@commands=3,connection_lost")
    assert [f.kind for f in faults] == ["camera_freeze", "vacuum_loss", "protective_stop", "connection_lost"]
    assert faults[0].camera == "hand" and faults[0].after_reads == 5 and faults[1].after_s == 2.5
    with pytest.raises(ConfigError, match="needs the camera"):
        parse_faults("camera_dead")
    with pytest.raises(ConfigError, match="trigger must be"):
        parse_faults("camera_dead:hand@when=3")
    with pytest.raises(ConfigError, match="camera_smoke"):
        parse_faults("camera_smoke:hand")
    with pytest.raises(ConfigError, match="cannot count camera reads"):
        parse_faults("vacuum_loss@reads=2")


@pytest.fixture
def cell(sim_cell_config, led_config, make_cell):
    cell = make_cell(sim_cell_config, led_config)
    cell.connect()
    return cell


def _arm(cell, spec):
    world = cell.simulation
    world.faults.arm(world.time, parse_faults(spec))
    return world


def test_camera_freeze_is_refused_as_stale(cell):
    world = _arm(cell, "camera_freeze:hand@reads=2")
    camera = cell.cameras["hand"]
    camera.read(), camera.read()
    with pytest.raises(StaleFrameError):
        camera.read()
    assert [i.kind for i in world.faults.injections] == ["camera_freeze"]
    cell.cameras["inhand"].read()  # the other camera is unaffected


def test_dropped_frames_skip_numbers_but_still_arrive(cell):
    _arm(cell, "camera_drop:hand")
    camera = cell.cameras["hand"]
    numbers = [camera.read().frame_number for _ in range(4)]
    assert np.all(np.diff(numbers) == 2)


def test_late_frames_arrive_after_their_timestamp(cell):
    _arm(cell, "camera_late:inhand@reads=0")
    frame = cell.cameras["inhand"].read()
    assert cell.clock.now() - frame.timestamp_s == pytest.approx(0.3, abs=0.01)


def test_a_dead_camera_times_out(cell):
    _arm(cell, "camera_dead:hand@reads=1")
    cell.cameras["hand"].read()
    start = cell.clock.now()
    with pytest.raises(FrameTimeoutError):
        cell.cameras["hand"].read(timeout_s=0.25)
    assert cell.clock.now() - start == pytest.approx(0.25, abs=0.01)


def test_vacuum_loss_drops_the_product_and_the_gripper_says_so(cell):
    world = cell.simulation
    world.reset_scene(filled=1, held=True)
    cell.gripper.activate()
    _arm(cell, "vacuum_loss@s=0.3")
    cell.gripper.require_object()
    cell.clock.sleep_until(cell.clock.now() + 0.5)
    assert world.held_product() is None
    with pytest.raises(ObjectLostError, match="lost the product"):
        cell.gripper.require_object()


def test_protective_stop_stops_a_moving_arm(cell):
    world = _arm(cell, "protective_stop@commands=2")
    cell.arm.speed_l([0.01, 0, 0, 0, 0, 0])
    cell.arm.speed_l([0.01, 0, 0, 0, 0, 0])
    with pytest.raises(ProtectiveStopError):
        cell.arm.speed_l([0.01, 0, 0, 0, 0, 0])
    cell.clock.sleep_until(cell.clock.now() + 0.1)
    assert np.linalg.norm(world.tcp_velocity()[:3]) < 1e-3


def test_protective_stop_by_time_while_moving(cell):
    world = _arm(cell, "protective_stop@s=0.2")
    cell.arm.speed_l([0.01, 0, 0, 0, 0, 0])
    cell.clock.sleep_until(cell.clock.now() + 0.4)
    assert world.controller.protective_stop and np.linalg.norm(world.tcp_velocity()[:3]) < 1e-3
    with pytest.raises(ProtectiveStopError):
        cell.arm.move_l(pose(cell.arm.tcp_pose()[:2], 0.2))


def test_lost_connection_raises_and_the_watchdog_stops_the_arm(cell):
    world = _arm(cell, "connection_lost@commands=1")
    cell.arm.speed_l([0.01, 0, 0, 0, 0, 0])
    with pytest.raises(ConnectionLostError, match="stopped answering"):
        cell.arm.speed_l([0.01, 0, 0, 0, 0, 0])
    with pytest.raises(ConnectionLostError):
        cell.arm.tcp_pose()
    cell.clock.sleep_until(cell.clock.now() + 0.1)
    assert np.linalg.norm(world.tcp_velocity()[:3]) < 1e-3


def test_faults_from_the_cell_config(sim_cell_config, led_config, make_world):
    world = make_world(sim_cell_config, led_config, faults=[Fault(kind="vacuum_loss", after_s=0.5)])
    assert world.held_product() is not None
    world.advance_to(1.0)
    assert world.held_product() is None and world.faults.injections[0].kind == "vacuum_loss"


def test_realtime_clock_runs_on_wall_time_and_shows_compute_as_time_passing(sim_cell_config, led_config, make_cell):
    import time

    realtime = sim_cell_config.model_copy(update={"sim": sim_cell_config.sim_world.model_copy(update={"realtime": True})})
    cell = make_cell(realtime, led_config)
    cell.connect()
    t0, wall0 = cell.clock.now(), time.perf_counter()
    cell.clock.sleep_until(t0 + 0.3)
    assert time.perf_counter() - wall0 >= 0.29  # physics held back to the wall clock
    t1 = cell.clock.now()
    time.sleep(0.2)  # "computing": the clock moves on although no physics ran
    assert cell.clock.now() - t1 >= 0.19 and cell.simulation.time <= t1 + 0.01
