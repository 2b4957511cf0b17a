"""The drift-free fixed-rate schedule on an exact, fake clock."""

from __future__ import annotations

import pytest

from ihvs.clock import Spinner


class FakeClock:
    def __init__(self):
        self.t = 100.0
        self.sleeps = []

    def now(self):
        return self.t

    def sleep_until(self, t):
        self.sleeps.append(t)
        self.t = max(self.t, t)


def test_deadlines_do_not_drift_with_work_time():
    clock = FakeClock()
    spinner = Spinner(clock, 0.5)
    for _ in range(10):
        clock.t += 0.137  # work inside the tick
        assert spinner.wait() == 0.0
    assert clock.sleeps == pytest.approx([100.0 + 0.5 * k for k in range(1, 11)])


def test_a_late_tick_reports_its_slip_and_the_schedule_keeps_its_phase():
    clock = FakeClock()
    spinner = Spinner(clock, 0.5)
    clock.t += 0.6  # 0.1 s past the first deadline
    assert spinner.wait() == pytest.approx(0.1)
    clock.t += 0.1
    assert spinner.wait() == 0.0
    assert clock.t == pytest.approx(101.0)
