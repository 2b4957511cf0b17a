"""The stage check: does the hand crop make every stage of a box look alike?

One model serves every stage only if, through the crop, the goal view of stage 2, 3 or 4 looks
like that of stage 1 (DESIGN section 1). "Alike" is measured against what the model must tell
apart: a 1 mm move. Views are compared at the goal and at the corners of the start region
(the same pose relative to each stage's goal), as the 64 x 64 model inputs, by their mean
absolute difference in grey levels (0-255, all three channels).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ihvs.calibration.capture import START_CORNERS
from ihvs.calibration.scenes import START_SPREAD_MM, Scene, Taught, go_to, goal_pose, offset, read_at
from ihvs.config import ProductConfig
from ihvs.crop import Crop

STAGES = (1, 2, 3, 4)
SHIFT_MM = 1.0
# Stages count as alike when they differ by less than this share of a 1 mm move: the model
# then reads the same position at every stage to within a fraction of a millimetre.
ALIKE_SHARE = 0.25


def difference(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute difference of two model inputs, in grey levels."""
    return float(np.mean(np.abs(a.astype(np.float32) - b.astype(np.float32))))


@dataclass
class StageCheck:
    crop: Crop
    stage_diff: dict[int, float]  # stage k vs stage 1, worst over the poses compared
    shift_diff: dict[str, float]  # stage 1 goal vs the goal moved 1 mm along robot X / Y
    poses_compared: int = 1
    goal_poses: dict[int, list[float]] = field(default_factory=dict)

    @property
    def worst_stage(self) -> float:
        return max(self.stage_diff.values())

    @property
    def one_mm(self) -> float:
        """The smaller of the two 1 mm differences: the move hardest to see."""
        return min(self.shift_diff.values())

    @property
    def ratio(self) -> float:
        return self.worst_stage / max(self.one_mm, 1e-9)

    @property
    def alike(self) -> bool:
        return self.ratio <= ALIKE_SHARE

    def report(self) -> list[str]:
        lines = [f"stage check of hand crop {self.crop.as_list()} (64x64 inputs, mean absolute difference, grey levels):"]
        for stage, value in self.stage_diff.items():
            lines.append(f"  stage {stage} vs stage 1: {value:.2f}")
        lines.append("  1 mm move at stage 1: " + ", ".join(f"{axis} {value:.2f}" for axis, value in self.shift_diff.items()))
        verdict = "alike" if self.alike else "NOT alike"
        lines.append(
            f"  stages differ by {self.ratio:.3f} of a 1 mm move (worst over {self.poses_compared} poses per stage; "
            f"alike below {ALIKE_SHARE}): {verdict}"
        )
        return lines

    def warning(self) -> str | None:
        if self.alike:
            return None
        return (
            f"warning: through crop {self.crop.as_list()} the stages look different ({self.ratio:.2f} of a 1 mm move, "
            f"more than {ALIKE_SHARE}): one model will not serve every stage. Keep the crop on the previous product's "
            "free edge and the place next to it, away from the wall or older neighbour beyond it and from the held "
            "product (try 'ihvs calibrate crop --camera hand --auto')"
        )


def stage_check(cell, product: ProductConfig, crop: Crop, stager, taught: Taught | None = None,
                with_starts: bool = True) -> StageCheck:
    """Capture the stage views through ``crop`` and compare them; ``taught`` overrides the
    configured goal of a stage (on the real cell). ``with_starts=False`` compares the goals only."""
    moves = [(0.0, 0.0)] + ([(sx * START_SPREAD_MM, sy * START_SPREAD_MM) for sx, sy in START_CORNERS] if with_starts else [])
    inputs: dict[int, list[np.ndarray]] = {}
    goals = {}
    shifted = {}
    for stage in STAGES:
        stager.prepare(Scene(stage, held=True))
        goal = goal_pose(product, stage, 0.0, taught)
        goals[stage] = [round(float(v), 4) for v in goal[:3]]
        inputs[stage] = [crop.apply(read_at(cell, "hand", offset(goal, dx, dy))[0]) for dx, dy in moves]
        if stage == STAGES[0]:
            for axis, (dx, dy) in (("X", (SHIFT_MM, 0.0)), ("Y", (0.0, SHIFT_MM))):
                shifted[axis] = crop.apply(read_at(cell, "hand", offset(goal, dx, dy))[0])
        go_to(cell.arm, goal)
    first = inputs[STAGES[0]]
    stage_diff = {k: max(difference(a, b) for a, b in zip(first, inputs[k])) for k in STAGES[1:]}
    shift_diff = {axis: difference(first[0], image) for axis, image in shifted.items()}
    return StageCheck(crop, stage_diff, shift_diff, len(moves), goals)
