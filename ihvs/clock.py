"""The clock the control loop runs on: wall time on hardware, simulated time in the sim.

Injected rather than read from ``time`` so that a sim run is deterministic and runs faster
than real time, and so that the loop's timing can be tested exactly.
"""

from __future__ import annotations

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
    """Drift-free fixed-rate schedule: each deadline is the previous one plus the period."""

    def __init__(self, clock: Clock, period_s: float):
        if period_s <= 0:
            raise ValueError("period_s must be positive")
        self.clock = clock
        self.period_s = period_s
        self.deadline = clock.now() + period_s

    def wait(self) -> float:
        """Sleep until the next deadline; return the slip (how late we already were, >= 0)."""
        now = self.clock.now()
        slip = max(0.0, now - self.deadline)
        if slip == 0.0:
            self.clock.sleep_until(self.deadline)
        self.deadline += self.period_s
        return slip
