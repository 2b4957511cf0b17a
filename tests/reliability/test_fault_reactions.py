"""Every fault kind, injected into one packing stage in the simulated cell (pick at the supply,
transfer, servo, lower, release), through the same code as on the real cell: the arm stands
still within one control period of the injection (sim ground truth), the error is typed and
says what happened, nothing is released but over the intended slot, and on abort the product
stays in the hand unless the injected leak took it. Retries only where they are safe."""

from __future__ import annotations

import pytest

from ihvs.drivers.errors import (
    ConnectionLostError,
    FrameTimeoutError,
    LateFrameError,
    ObjectLostError,
    ProtectiveStopError,
    StaleFrameError,
)
from ihvs.errors import ControlError
from ihvs.model_faults import with_model_faults
from ihvs.packing import PackSettings, pack_stage
from ihvs.sim.faults import parse_faults

PERIOD_S = 0.5  # the sim cell's 2 Hz


PICK_OFFSET_M = 0.008  # off the product's centre: the servo has 8 mm to go, several ticks


def run_stage(cell, product, truth, stand_still, spec, control=None):
    """One stage into slot 1 with ``spec`` armed at its start; returns what a test checks."""
    world = cell.simulation
    watch = stand_still(world)
    world.faults.arm(world.time, parse_faults(spec))
    events, incidents = len(world.vacuum.events), len(cell.incidents)
    estimator = with_model_faults(truth(world), cell)
    control = control or cell.config.control
    error = None
    try:
        pack_stage(cell, product, estimator, control, PackSettings(stages=1), 1, product.slot_xy(1), PICK_OFFSET_M)
    except (ControlError, ObjectLostError, StaleFrameError, FrameTimeoutError, ProtectiveStopError, ConnectionLostError) as exc:
        error = exc
    ended = world.time
    world.advance_to(world.time + PERIOD_S)  # whatever the arm does next shows in the samples
    injected = world.faults.injections[-1] if world.faults.injections else None
    return {
        "error": error, "injected": injected, "watch": watch, "ended": ended,
        "events": [e[1] for e in world.vacuum.events[events:]], "incidents": cell.incidents[incidents:],
        "held": world.held_product() is not None, "placement": world.placement(_in_slot(world, 1), 1),
    }


def _in_slot(world, slot):
    import numpy as np

    centre = world.slot_xy(slot)
    return int(np.argmin([np.linalg.norm(world.product_pose(i)[0][:2] - centre) for i in range(world.product.box.slots)]))


def assert_safe_abort(outcome, error_type, message, held=True):
    error, injected, watch = outcome["error"], outcome["injected"], outcome["watch"]
    assert isinstance(error, error_type), repr(error)
    assert message in str(error)
    assert injected is not None, "the fault never fired: the test would prove nothing"
    stop = watch.after(injected.time_s)
    assert stop is not None and stop <= PERIOD_S, f"arm still after {stop} s"
    assert not watch.moving_after(outcome["ended"]), "the arm moved again after the abort"
    assert "release" not in outcome["events"], "released after a fault"
    assert outcome["held"] is held


def assert_placed(outcome, product):
    assert outcome["error"] is None, repr(outcome["error"])
    assert outcome["events"].count("release") == 1
    placement = outcome["placement"]
    assert max(abs(e) for e in placement.error_xy_mm) < product.box.clearance_mm / 2 and not placement.touching


def test_a_frozen_camera_stops_the_servo(supply_cell, led_config, truth, stand_still):
    outcome = run_stage(supply_cell, led_config, truth, stand_still, "camera_freeze:hand@reads=2")
    assert_safe_abort(outcome, StaleFrameError, "frozen or replaying")
    assert len(outcome["incidents"]) == 1, "one re-read, then the abort"


def test_a_single_frozen_frame_is_read_again_after_a_stop_and_the_stage_completes(supply_cell, led_config, truth, stand_still):
    outcome = run_stage(supply_cell, led_config, truth, stand_still, "camera_freeze:hand@reads=2@for=1")
    assert_placed(outcome, led_config)
    (incident,) = outcome["incidents"]
    assert incident.error == "StaleFrameError" and "read again" in incident.action
    assert outcome["watch"].after(outcome["injected"].time_s) <= PERIOD_S  # stopped before looking again


def test_without_rereads_a_single_frozen_frame_aborts(supply_cell, led_config, truth, stand_still):
    control = supply_cell.config.control
    no_retry = control.model_copy(update={"retry": control.retry.model_copy(update={"frame_rereads": 0})})
    outcome = run_stage(supply_cell, led_config, truth, stand_still, "camera_freeze:hand@reads=2@for=1", no_retry)
    assert_safe_abort(outcome, StaleFrameError, "frozen")
    assert outcome["incidents"] == []


def test_late_frames_stop_the_servo(supply_cell, led_config, truth, stand_still):
    outcome = run_stage(supply_cell, led_config, truth, stand_still, "camera_late:hand@reads=2")
    assert_safe_abort(outcome, LateFrameError, "later than the camera's usual latency")


def test_one_late_frame_is_read_again_and_the_stage_completes(supply_cell, led_config, truth, stand_still):
    outcome = run_stage(supply_cell, led_config, truth, stand_still, "camera_late:hand@reads=2@for=1")
    assert_placed(outcome, led_config)
    assert [i.error for i in outcome["incidents"]] == ["LateFrameError"]


def test_a_dead_camera_stops_the_arm_within_a_period(supply_cell, led_config, truth, stand_still):
    outcome = run_stage(supply_cell, led_config, truth, stand_still, "camera_dead:hand@reads=2")
    assert_safe_abort(outcome, FrameTimeoutError, "no frame within 0.25 s")


def test_dropped_frames_leave_fresh_frames_and_the_stage_completes(supply_cell, led_config, truth, stand_still):
    outcome = run_stage(supply_cell, led_config, truth, stand_still, "camera_drop:hand@reads=1")
    assert outcome["injected"] is not None
    assert_placed(outcome, led_config)


def test_a_product_lost_in_transfer_stops_the_arm_and_is_not_gripped_again(supply_cell, led_config, truth, stand_still):
    outcome = run_stage(supply_cell, led_config, truth, stand_still, "vacuum_loss@moves=3@s=1.5")
    assert_safe_abort(outcome, ObjectLostError, "lost the product", held=False)
    assert outcome["events"] == ["leak"] and outcome["incidents"] == []
    assert outcome["watch"].after(outcome["injected"].time_s) <= 0.15  # the move's watch polls at 20 Hz


def test_a_product_lost_while_servoing_stops_the_arm_at_once(supply_cell, led_config, truth, stand_still):
    outcome = run_stage(supply_cell, led_config, truth, stand_still, "vacuum_loss@commands=2")
    assert_safe_abort(outcome, ObjectLostError, "lost the product", held=False)
    assert outcome["watch"].after(outcome["injected"].time_s) <= 0.15  # checked between ticks at 10 Hz


def test_a_product_lost_at_the_supply_is_gripped_again(supply_cell, led_config, truth, stand_still):
    outcome = run_stage(supply_cell, led_config, truth, stand_still, "vacuum_loss@moves=2")
    assert_placed(outcome, led_config)
    assert outcome["events"] == ["leak", "release"]
    (incident,) = outcome["incidents"]
    assert incident.error == "ObjectLostError" and "still at the supply" in incident.action


def test_without_regrips_a_product_lost_at_the_supply_aborts(supply_cell, led_config, truth, stand_still):
    control = supply_cell.config.control
    no_retry = control.model_copy(update={"retry": control.retry.model_copy(update={"supply_regrips": 0})})
    outcome = run_stage(supply_cell, led_config, truth, stand_still, "vacuum_loss@moves=2", no_retry)
    assert_safe_abort(outcome, ObjectLostError, "lost the product", held=False)


def test_a_protective_stop_while_servoing_is_not_retried(supply_cell, led_config, truth, stand_still):
    outcome = run_stage(supply_cell, led_config, truth, stand_still, "protective_stop@commands=2")
    assert_safe_abort(outcome, ProtectiveStopError, "protective stop")
    assert outcome["incidents"] == [] and supply_cell.simulation.controller.protective_stop


def test_a_lost_connection_is_stopped_by_the_watchdog_and_not_retried(supply_cell, led_config, truth, stand_still):
    outcome = run_stage(supply_cell, led_config, truth, stand_still, "connection_lost@commands=2@s=0.2")
    assert_safe_abort(outcome, ConnectionLostError, "stopped answering")
    stop = outcome["watch"].after(outcome["injected"].time_s)
    assert 0.09 <= stop <= 0.2, "the controller's watchdog, not ihvs, stops a silent arm"
    assert outcome["incidents"] == []


@pytest.mark.parametrize("spec, message", [("model_nan@reads=3", "expected 2 finite numbers"), ("model_huge@reads=3", "implausible")])
def test_a_broken_model_output_stops_the_arm_and_nothing_moves_on_it(supply_cell, led_config, truth, stand_still, spec, message):
    outcome = run_stage(supply_cell, led_config, truth, stand_still, spec)
    assert_safe_abort(outcome, ControlError, message)
    assert outcome["watch"].after(outcome["injected"].time_s) <= 0.05
