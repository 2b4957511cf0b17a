"""Model faults for the simulated cell: an estimator whose outputs turn NaN or absurdly large when
the sim's fault injector says so (kinds ``model_nan`` and ``model_huge`` of ``ihvs.sim.faults``).

    estimator = with_model_faults(load_estimator(path, cell_config, product), cell)

The wrapper asks the injector of the cell's simulated world at every estimate (``hand_position``
and ``goal`` alike count as reads of the model, ``model_nan@reads=3``), so a plan from the cell
config (``sim.faults``) or from ``ihvs eval --faults`` drives it like any device fault. The loop
sees the corrupted estimate exactly as it would see a broken model on the real cell.
"""

from __future__ import annotations

import numpy as np

from ihvs.control import Goal

# Finite, but a kilometre: what a numerically broken network can put out. Any plausibility
# check must catch it; a loop without one would drive at full speed towards it.
HUGE_M = 1000.0


def corrupt(values, kind: str) -> np.ndarray:
    """``values`` as the fault ``kind`` turns them: all NaN, or HUGE_M with their signs kept."""
    array = np.asarray(values, dtype=float)
    if kind == "model_nan":
        return np.full_like(array, np.nan)
    return np.where(array < 0, -HUGE_M, HUGE_M)


class FaultyEstimator:
    """Wraps an estimator; passes everything through unless a model fault is in force."""

    def __init__(self, inner, world):
        self.inner, self.world = inner, world

    def __getattr__(self, name):
        return getattr(self.inner, name)  # method, approach, trust_region, guard, ...

    def _fault(self) -> str | None:
        fault = self.world.faults.model_fault(self.world.time)
        return fault.kind if fault is not None else None

    def hand_position(self, image64):
        x, x_std = self.inner.hand_position(image64)
        kind = self._fault()
        return (corrupt(x, kind), corrupt(x_std, kind)) if kind else (x, x_std)

    def goal(self, inhand64) -> Goal:
        goal = self.inner.goal(inhand64)
        kind = self._fault()
        if kind is None:
            return goal
        return Goal(corrupt(goal.mean_m, kind), corrupt(goal.std_m, kind), goal.correction_m)


def with_model_faults(estimator, cell):
    """``estimator`` wrapped for the model faults of ``cell``'s simulated world; unchanged on a
    real cell (which has no injector)."""
    world = getattr(cell, "simulation", None)
    if world is None or isinstance(estimator, FaultyEstimator):
        return estimator
    return FaultyEstimator(estimator, world)
