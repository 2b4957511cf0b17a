"""Sequential packing: the paper's Algorithm 1 through the device interfaces only, so the same
code packs the real cell and the simulated one.

    with open_cell(cell_config, product) as cell:
        cell.gripper.activate()
        stages = pack_sequence(cell, product, estimator, cell_config.control, PackSettings(stages=4))

Per stage n (slot ``first_slot + n - 1``; the slot before the first holds the product a worker
put there): pick the next product at the supply, lift to the servo height, move to the start
pose p_0, read ``I_z`` and estimate the goal, servo, make the estimator's final correction
(the CFIL baseline's; none for ihVS-NVAE), lower straight down, release, lift. p_T is the TCP
position the product was lowered from.

The next start, p_0 of stage n + 1, follows ``start_rule``:

- ``"step"`` (default): one slot pitch along X from p_T, on the row's Y of the box layout:
  ``p_0 = (x_T + pitch, y_slot)``. The next slot lies one pitch (50-84 mm) from p_T, far
  outside the random walk the model was trained on, so the literal rule would start every
  stage after the first outside the trained region. Y comes from the layout because y_T carries
  the previous product's suction offset (up to +-10 mm), which the next product does not share;
  from the layout the start lies within the suction range of the goal, as in training;
- ``"literal"``: ``p_0 = p_T``, as Algorithm 1 writes it.

The first stage starts above its slot's nominal centre (the product config's ``slot_xy``).

Faults: every move with a product on the pads is watched (the gripper checked while it runs),
so a product lost in transfer stops the arm at once and is never followed by a release. A grip
that fails, or a product dropped while lifting it, at the supply is gripped again up to
``control.retry.supply_regrips`` times: it still lies there. Nothing else is retried. With an
estimator that carries an OOD guard (``ihvs.guard``), the in-hand image is checked before the
servo, the hand image before the servo and again before lowering; a refusal is a ``GuardError``
with the product still held.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ihvs.cell import Cell
from ihvs.config import ControlConfig, ProductConfig, pose
from ihvs.control import SETTLE_S, Estimator, Goal, ServoResult, model_input, move_by_estimate, read_goal, servo
from ihvs.drivers.errors import GripError, ObjectLostError
from ihvs.errors import ConfigError, ControlError

log = logging.getLogger(__name__)

START_RULES = ("step", "literal")


@dataclass(frozen=True)
class PackSettings:
    stages: int = 4
    first_slot: int = 1
    start_rule: str = "step"
    # Lower only if the servo's last estimate puts the goal closer than this; further off, the
    # product would be lowered onto a wall or a neighbour.
    place_max_error_mm: float = 1.0
    guard: bool = True  # use the estimator's OOD guard, if it has one

    def check(self, product: ProductConfig) -> None:
        problems = []
        if self.start_rule not in START_RULES:
            problems.append(f"start rule {self.start_rule!r} is not one of {', '.join(START_RULES)}")
        if self.first_slot < 1:
            problems.append("the first slot must be 1 or more: the slot before it holds the pre-placed product")
        last = self.first_slot + self.stages - 1
        if self.stages < 1 or last >= product.box.slots:
            problems.append(
                f"{self.stages} stages from slot {self.first_slot} need slots up to {last}; the box of {product.name} "
                f"has slots 0..{product.box.slots - 1} (at most {product.box.slots - self.first_slot} stages)"
            )
        if self.place_max_error_mm <= 0:
            problems.append("place_max_error_mm must be positive")
        if problems:
            raise ConfigError("packing settings: " + "; ".join(problems))


@dataclass
class Positioning:
    """Start pose to goal: what the in-hand camera said, what the servo did, where it ended."""

    start_xy: np.ndarray
    goal: Goal
    servo: ServoResult
    final_xy: np.ndarray  # p_T: the TCP after the servo and the correction


@dataclass
class StageResult:
    stage: int
    slot: int
    pick_xy: np.ndarray
    positioning: Positioning
    seconds: float  # on the cell's clock, pick to lifted after release

    def summary(self) -> dict:
        p = self.positioning
        return {
            "stage": self.stage, "slot": self.slot, "pick_xy_m": self.pick_xy.tolist(),
            "start_xy_m": p.start_xy.tolist(), "goal_m": p.goal.mean_m.tolist(), "goal_std_m": p.goal.std_m.tolist(),
            "correction_m": p.goal.correction_m.tolist(), "place_xy_m": p.final_xy.tolist(),
            "converged": p.servo.converged, "ticks": p.servo.ticks, "servo_s": p.servo.duration_s,
            "estimated_error_mm": float(np.linalg.norm(p.servo.error_m) * 1000.0), "seconds": self.seconds,
        }


def _settle(cell: Cell) -> None:
    cell.clock.sleep_until(cell.clock.now() + SETTLE_S)


def pick_from_supply(cell: Cell, product: ProductConfig, offset_y_m: float = 0.0, regrips: int = 0) -> np.ndarray:
    """Approach from above, descend onto the product, grip, lift straight up to the servo height.
    ``offset_y_m`` moves the pick point along the product's long axis (evaluation varies it the
    way the products' positions vary at a real supply). A failed grip or a product lost during
    the lift is tried again ``regrips`` times (it lies at the supply still). Returns the pick XY."""
    xy = np.array(product.supply.xy_m, dtype=float) + (0.0, offset_y_m)
    for attempt in range(regrips + 1):
        cell.arm.move_l(pose(xy, product.supply_pick_z_m + product.motion.approach_mm / 1000.0))
        cell.arm.move_l(pose(xy, product.supply_pick_z_m))
        try:
            cell.gripper.grip()
            cell.arm.move_l(pose(xy, product.servo_z_m), watch=cell.gripper.require_object)
            return xy
        except (GripError, ObjectLostError) as exc:
            cell.arm.stop()
            if attempt == regrips:
                raise
            cell.note(exc, f"the product is still at the supply: gripping it again (retry {attempt + 1} of {regrips})")
            _settle(cell)  # a product that just fell comes to rest before the pads come down on it
    raise AssertionError("unreachable")  # the loop returns or raises


def _guard(estimator: Estimator, use: bool):
    return getattr(estimator, "guard", None) if use else None


def position(
    cell: Cell, product: ProductConfig, estimator: Estimator, control: ControlConfig, start_xy, use_guard: bool = True,
) -> Positioning:
    """Move to p_0, estimate the goal from ``I_z``, servo (or, for an estimator whose ``approach``
    is ``"one_shot"``, move once by the estimate), apply the final correction. With the
    estimator's guard, the in-hand and hand views are checked before the servo."""
    start = np.asarray(start_xy, dtype=float)
    cell.arm.move_l(pose(start, product.servo_z_m), watch=cell.gripper.require_object)
    _settle(cell)
    guard = _guard(estimator, use_guard)
    inspect = (lambda image: guard.check_inhand(image).require("servo with this product")) if guard else None
    goal = read_goal(cell, product, estimator, control, inspect)
    if guard is not None:
        guard.check_hand(model_input(cell, product, "hand", control)).require("servo from this view")
    if getattr(estimator, "approach", "servo") == "one_shot":
        result = move_by_estimate(cell, product, estimator, goal.mean_m, control)
    else:
        result = servo(cell, product, estimator, goal.mean_m, control)
    if np.any(goal.correction_m):
        tcp = cell.arm.tcp_pose()
        cell.arm.move_l(pose(tcp[:2] + goal.correction_m, product.servo_z_m), watch=cell.gripper.require_object)
    cell.gripper.require_object()
    return Positioning(start, goal, result, cell.arm.tcp_pose()[:2].copy())


def place(cell: Cell, product: ProductConfig) -> np.ndarray:
    """Lower straight down from where the TCP is, release, lift back. Returns the place XY."""
    xy = cell.arm.tcp_pose()[:2].copy()
    cell.gripper.require_object()  # never release anything but the product, over its slot
    cell.arm.move_l(pose(xy, product.place_z_m), watch=cell.gripper.require_object)
    cell.gripper.release()
    cell.arm.move_l(pose(xy, product.servo_z_m))
    return xy


def next_start(rule: str, place_xy: np.ndarray, product: ProductConfig) -> np.ndarray:
    """p_0 of the next stage from p_T of this one (see the module docstring)."""
    if rule == "literal":
        return np.array(place_xy, dtype=float)
    return np.array([place_xy[0] + product.pitch_m, product.box.slot0_xy_m[1]], dtype=float)


def pack_stage(
    cell: Cell, product: ProductConfig, estimator: Estimator, control: ControlConfig, settings: PackSettings,
    stage: int, start_xy, pick_offset_m: float = 0.0, on_picked: Callable[[int], None] | None = None,
) -> StageResult:
    """One stage of Algorithm 1 (``stage`` counts from 1). The cell must be connected and the
    gripper activated. On any error the arm is stopped and the product is not released."""
    slot = settings.first_slot + stage - 1
    started = cell.clock.now()
    try:
        pick_xy = pick_from_supply(cell, product, pick_offset_m, control.retry.supply_regrips)
        if on_picked is not None:
            on_picked(stage)
        result = position(cell, product, estimator, control, start_xy, settings.guard)
        estimated = float(np.linalg.norm(result.servo.error_m) * 1000.0)
        if not estimated < settings.place_max_error_mm:
            raise ControlError(
                f"stage {stage}: after {result.servo.ticks} ticks the estimate still puts slot {slot} {estimated:.1f} mm "
                f"away (placing needs under {settings.place_max_error_mm} mm): not lowering; the product is still held"
            )
        guard = _guard(estimator, settings.guard)
        if guard is not None:
            guard.check_hand(model_input(cell, product, "hand", control)).require(f"lower the product into slot {slot}")
        place(cell, product)
    finally:
        cell.arm.stop()
    log.info("stage %d: slot %d, %d ticks, estimated error %.2f mm", stage, slot, result.servo.ticks, estimated)
    return StageResult(stage, slot, pick_xy, result, cell.clock.now() - started)


def pack_sequence(
    cell: Cell, product: ProductConfig, estimator: Estimator, control: ControlConfig, settings: PackSettings,
    pick_offsets_m=None, on_stage: Callable[[StageResult], bool] | None = None,
    on_picked: Callable[[int], None] | None = None,
) -> list[StageResult]:
    """Run ``settings.stages`` stages. ``on_stage`` sees each finished stage and returns whether to
    go on (evaluation stops a sequence at its first failure)."""
    settings.check(product)
    offsets = np.zeros(settings.stages) if pick_offsets_m is None else np.asarray(pick_offsets_m, dtype=float)
    start = product.slot_xy(settings.first_slot)
    results = []
    for stage in range(1, settings.stages + 1):
        result = pack_stage(cell, product, estimator, control, settings, stage, start, float(offsets[stage - 1]), on_picked)
        results.append(result)
        if on_stage is not None and not on_stage(result):
            break
        start = next_start(settings.start_rule, result.positioning.final_xy, product)
    return results
