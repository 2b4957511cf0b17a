"""The control loop on a manual clock with recording fakes: schedule, overruns, commands, exits."""

from __future__ import annotations

import numpy as np
import pytest

from ihvs.control import servo
from ihvs.drivers.base import FrameTimeoutError, ObjectLostError, StaleFrameError
from ihvs.errors import ControlError


def run(r):
    return servo(r.cell, r.product, r.estimator, r.estimator.goal_xy, r.control)


def test_ticks_start_on_drift_free_deadlines_whatever_the_work_takes(rig):
    r = rig(max_ticks=8, tolerance_mm=0.001)
    r.camera.read_cost_s = 0.02
    r.estimator.on_call = lambda n: 0.05 + 0.03 * (n % 3)  # uneven compute, always inside the period
    start = r.clock.now()
    result = run(r)
    starts = [record.clock_s for record in result.log]
    assert starts == pytest.approx([start + 0.5 * k for k in range(8)])
    assert all(record.slip_s == 0.0 and not record.missed for record in result.log)
    assert not result.converged and result.reason == "max_ticks" and result.ticks == 8


def test_a_late_tick_is_logged_and_the_schedule_keeps_its_phase(rig):
    r = rig(max_ticks=6, tolerance_mm=0.001)
    r.estimator.on_call = lambda n: 0.6 if n == 2 else None  # tick 1 overruns tick 2's deadline by 0.1 s
    start = r.clock.now()
    result = run(r)
    late = result.log[2]
    assert late.missed and late.slip_s == pytest.approx(0.1, abs=1e-9)
    assert not any(record.missed for i, record in enumerate(result.log) if i != 2)
    # The tick after the late one is back on the grid: no burst, no drift.
    assert [record.clock_s for record in result.log[3:]] == pytest.approx([start + 0.5 * k for k in range(3, 6)])


def test_an_overrun_of_several_periods_skips_deadlines_instead_of_bursting(rig):
    r = rig(max_ticks=5, tolerance_mm=0.001)
    r.estimator.on_call = lambda n: 1.3 if n == 2 else None
    start = r.clock.now()
    result = run(r)
    assert result.log[2].missed
    # 0.5 + 1.3 s: the deadlines at 1.0 and 1.5 s are gone, the next on the grid is 2.0 s.
    assert result.log[3].clock_s == pytest.approx(start + 2.0)
    assert not result.log[3].missed


def test_a_run_of_missed_deadlines_stops_the_arm_and_raises(rig):
    r = rig(max_missed_deadlines=3)
    r.estimator.on_call = lambda n: 0.7  # every tick longer than the period
    with pytest.raises(ControlError, match="3 control ticks in a row missed"):
        run(r)
    assert r.arm.stopped
    assert r.gripper.releases == 0


def test_the_command_is_clipped_per_axis_and_the_log_holds_what_was_sent(rig):
    r = rig(start_xy=(0.0, 0.25), goal_xy=(0.05, 0.2485), max_ticks=1)
    result = run(r)
    record = result.log[0]
    # K * error = 1.2 * (0.05, -0.0015) = (0.06, -0.0018) m/s; X clipped to 0.01, Y kept.
    assert record.sent == pytest.approx([0.01, -0.0018, 0.0, 0.0, 0.0, 0.0])
    assert np.array_equal(r.arm.sent[0], record.sent)
    assert record.error_m == pytest.approx([0.05, -0.0015])


def test_the_arm_clips_again_and_the_log_shows_the_arms_command(rig):
    r = rig(goal_xy=(0.05, 0.30), max_ticks=1, max_speed_m_s=0.04)
    limits = r.arm.limits.model_copy(update={"max_speed_m_s": 0.02})
    r.arm.limits = limits
    record = run(r).log[0]
    assert np.linalg.norm(record.sent[:3]) == pytest.approx(0.02)  # the arm's norm limit
    assert "speed" in record.clipped_by
    assert np.array_equal(r.arm.sent[0], record.sent)


def test_converges_when_the_estimate_stays_within_tolerance_then_stops(rig):
    r = rig(start_xy=(0.0, 0.25), goal_xy=(0.004, 0.242))
    result = run(r)
    assert result.converged and result.reason == "converged"
    assert result.log[-1].action == "stop" and result.log[-2].action == "speed"
    assert np.linalg.norm(result.log[-1].error_m) < 0.0003 and np.linalg.norm(result.log[-2].error_m) < 0.0003
    assert r.arm.stopped
    assert np.linalg.norm(r.arm.tcp_pose()[:2] - (0.004, 0.242)) < 0.0003
    assert all(abs(v) <= 0.01 + 1e-12 for record in result.log for v in record.sent[:2])
    assert all(record.sent[2:] == [0.0] * 4 for record in result.log)


def test_noise_above_the_tolerance_never_converges_and_ends_at_the_tick_limit(rig):
    r = rig(max_ticks=12)
    r.estimator.noise_m = 0.002
    result = run(r)
    assert not result.converged and result.ticks == 12 and len(result.log) == 12
    assert r.arm.stopped


def test_a_stale_frame_stops_the_arm_and_raises(rig):
    r = rig()
    r.camera.repeat_after = 3
    with pytest.raises(StaleFrameError, match="again"):
        run(r)
    assert r.arm.stopped and r.arm.calls.count("speed_l") == 3
    assert r.gripper.releases == 0


def test_a_missing_frame_stops_the_arm_and_raises(rig):
    r = rig()
    r.camera.silent_after = 2
    with pytest.raises(FrameTimeoutError):
        run(r)
    assert r.arm.stopped and r.gripper.releases == 0


def test_an_exception_in_the_model_stops_the_arm(rig):
    r = rig()

    def fail(n):
        if n == 4:
            raise RuntimeError("model blew up")

    r.estimator.on_call = fail
    with pytest.raises(RuntimeError, match="model blew up"):
        run(r)
    assert r.arm.stopped and r.gripper.releases == 0


def test_ctrl_c_stops_the_arm(rig):
    r = rig()

    def interrupt(n):
        if n == 3:
            raise KeyboardInterrupt

    r.estimator.on_call = interrupt
    with pytest.raises(KeyboardInterrupt):
        run(r)
    assert r.arm.stopped and r.gripper.releases == 0


def test_a_lost_product_stops_the_arm_and_is_never_released(rig):
    r = rig()

    def drop(n):
        if n == 2:
            r.gripper.holding = False

    r.estimator.on_call = drop
    with pytest.raises(ObjectLostError):
        run(r)
    assert r.arm.stopped and r.gripper.releases == 0
    assert r.arm.calls.count("speed_l") == 2  # the tick after the drop sent nothing


def test_a_non_finite_estimate_stops_the_arm(rig):
    r = rig()
    r.estimator.hand_position = lambda image64: (np.array([np.nan, 0.0]), np.zeros(2))
    with pytest.raises(ControlError, match="finite"):
        run(r)
    assert r.arm.stopped and r.arm.sent == []


def test_the_spinner_counts_a_late_wake_up_as_slip_but_not_as_a_missed_deadline():
    from ihvs.clock import Spinner

    class OversleepingClock:
        t = 0.0

        def now(self):
            return self.t

        def sleep_until(self, t):
            self.t = max(self.t, t) + 0.002  # the OS wakes the thread 2 ms late

    clock = OversleepingClock()
    spinner = Spinner(clock, 0.5)
    assert spinner.wait() == pytest.approx(0.002) and not spinner.missed
    clock.t += 1.2  # the tick due at 1.0 s starts 0.702 s late; the one due at 1.5 s is skipped
    assert spinner.wait() == pytest.approx(0.702) and spinner.missed and spinner.skipped == 1
    assert spinner.deadline == pytest.approx(2.0)


def test_a_one_shot_move_goes_by_the_estimate_and_logs_the_displacement(rig):
    from ihvs.control import move_by_estimate

    r = rig(start_xy=(0.0, 0.25), goal_xy=(0.012, 0.238))
    result = move_by_estimate(r.cell, r.product, r.estimator, r.estimator.goal_xy, r.control)
    move, look = result.log
    assert move.action == "move" and move.sent[:2] == pytest.approx([0.012, -0.012])
    assert look.action == "look" and np.linalg.norm(look.error_m) < 1e-9
    assert r.arm.tcp_pose()[:2] == pytest.approx([0.012, 0.238])
    assert r.arm.calls.count("move_l") == 1 and r.arm.sent == [] and r.arm.stopped


def test_a_one_shot_move_checks_the_gripper_and_stops_on_a_stale_frame(rig):
    from ihvs.control import move_by_estimate

    r = rig()
    r.camera.repeat_after = 1  # the look after the move gets the same frame again
    with pytest.raises(StaleFrameError):
        move_by_estimate(r.cell, r.product, r.estimator, r.estimator.goal_xy, r.control)
    assert r.arm.stopped and r.gripper.releases == 0
