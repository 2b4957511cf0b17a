"""The clock the control loop runs on: wall time on hardware, simulated time in the sim.

Injected rather than read from ``time`` so that a sim run is deterministic and runs faster
than real time, and so that the loop's timing can be tested exactly.
"""

from __future__ import annotations

import math
import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on a monotonic time base."""

    def sleep_until(self, t: float) -> None:
        """Return once ``now() >= t`` (at once if already past)."""


class WallClock:
    """Monotonic wall time for the physical cell."""

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        remaining = t - time.monotonic()
        if remaining > 0:
            time.sleep(remaining)


class Spinner:
    """Drift-free fixed-rate schedule: deadlines lie on the grid ``start + k * period``.

    ``wait()`` sleeps until the next deadline and returns the slip: how late the tick after it
    starts, whether because the work overran the deadline (``missed`` is then True) or because
    the sleep woke late. After an overrun the schedule keeps its phase and skips the deadlines
    already past (counted in ``skipped``) rather than running a burst of late ticks to catch up.
    """

    def __init__(self, clock: Clock, period_s: float):
        if period_s <= 0:
            raise ValueError("period_s must be positive")
        self.clock = clock
        self.period_s = period_s
        self.deadline = clock.now() + period_s
        self.missed = False  # the last wait() found its deadline already past
        self.skipped = 0  # deadlines skipped after overruns, in total

    def wait(self) -> float:
        """Sleep until the next deadline; return the slip (how late the next tick starts, >= 0)."""
        now = self.clock.now()
        self.missed = now > self.deadline
        if not self.missed:
            self.clock.sleep_until(self.deadline)
            now = self.clock.now()
        slip = max(0.0, now - self.deadline)
        self.deadline += self.period_s
        if self.deadline <= now:
            # Overran by more than a period: the next tick is the first grid point still ahead.
            behind = math.floor((now - self.deadline) / self.period_s) + 1
            self.deadline += behind * self.period_s
            self.skipped += behind
        return slip
