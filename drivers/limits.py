"""Motion limits of the arm and the clipping every Arm driver applies before sending.

The numbers that bound the config values are the UR3e's own envelope with a margin; the values
a cell actually uses sit in its YAML, each with the reason for its margin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import Field, model_validator

from ihvs.drivers.errors import LimitError
from ihvs.schema import StrictModel

# UR3e envelope (data sheet): reach 500 mm from the base axis, TCP speed 1 m/s. We accept at most
# a quarter of the speed (collaborative use next to an operator) and stay 30 mm inside the reach.
UR3E_REACH_M = 0.500
REACH_MARGIN_M = 0.030
MAX_SERVO_SPEED_M_S = 0.25
MAX_MOVE_SPEED_M_S = 0.25
MAX_ACCELERATION_M_S2 = 1.5
MAX_ANGULAR_SPEED_RAD_S = 1.0
MIN_WORKSPACE_Z_M = -0.05  # TCP may reach slightly below the base plane (table top), not further


class Workspace(StrictModel):
    """Axis-aligned box the TCP must stay in, robot base frame, metres."""

    min_m: tuple[float, float, float]
    max_m: tuple[float, float, float]

    @model_validator(mode="after")
    def _check(self) -> "Workspace":
        lo, hi = np.array(self.min_m), np.array(self.max_m)
        if not np.all(lo < hi):
            raise ValueError(f"min_m {list(self.min_m)} must be below max_m {list(self.max_m)} on every axis")
        if lo[2] < MIN_WORKSPACE_Z_M:
            raise ValueError(f"min_m z {lo[2]} is below {MIN_WORKSPACE_Z_M} m: the TCP would go under the table")
        corners = [(x, y) for x in (lo[0], hi[0]) for y in (lo[1], hi[1])]
        far = max(math.hypot(x, y) for x, y in corners)
        if far > UR3E_REACH_M - REACH_MARGIN_M:
            raise ValueError(
                f"a corner of the box lies {far:.3f} m from the base axis; the UR3e reaches "
                f"{UR3E_REACH_M} m and we keep {REACH_MARGIN_M} m margin: shrink the box"
            )
        return self

    def contains(self, point, margin: float = 0.0) -> bool:
        p = np.asarray(point, dtype=float)[:3]
        return bool(np.all(p >= np.array(self.min_m) - margin) and np.all(p <= np.array(self.max_m) + margin))


class ArmLimits(StrictModel):
    """Limits enforced by every Arm driver itself, whatever the caller asks."""

    max_speed_m_s: float = Field(0.05, gt=0, le=MAX_SERVO_SPEED_M_S)
    max_angular_speed_rad_s: float = Field(0.2, gt=0, le=MAX_ANGULAR_SPEED_RAD_S)
    max_acceleration_m_s2: float = Field(0.25, gt=0, le=MAX_ACCELERATION_M_S2)
    move_speed: float = Field(0.10, gt=0, le=MAX_MOVE_SPEED_M_S)
    move_acceleration: float = Field(0.5, gt=0, le=MAX_ACCELERATION_M_S2)
    # How long one speed command may hold before the next replaces it: the box is enforced over it.
    command_horizon_s: float = Field(0.5, gt=0, le=2.0)
    workspace: Workspace


@dataclass(frozen=True)
class VelocityCommand:
    """What an Arm actually sent: velocity after clipping, acceleration, and what clipped it."""

    velocity: np.ndarray
    acceleration: float
    clipped_by: tuple[str, ...] = ()


def clip_velocity(velocity, acceleration: float | None, pose, limits: ArmLimits) -> VelocityCommand:
    """Clip a TCP twist to the speed limits and so that it cannot leave the workspace box
    within the command horizon. Raises ``LimitError`` for a non-finite or malformed request."""
    v = np.array(velocity, dtype=float).reshape(-1)
    if v.shape != (6,) or not np.all(np.isfinite(v)):
        raise LimitError(f"velocity must be 6 finite numbers [vx vy vz wx wy wz], got {velocity!r}; nothing sent")
    reasons: list[str] = []
    linear = np.linalg.norm(v[:3])
    if linear > limits.max_speed_m_s:
        v[:3] *= limits.max_speed_m_s / linear
        reasons.append("speed")
    angular = np.linalg.norm(v[3:])
    if angular > limits.max_angular_speed_rad_s:
        v[3:] *= limits.max_angular_speed_rad_s / angular
        reasons.append("angular speed")
    p = np.asarray(pose, dtype=float)[:3]
    lo, hi = np.array(limits.workspace.min_m), np.array(limits.workspace.max_m)
    h = limits.command_horizon_s
    for axis in range(3):
        # Fastest speed that keeps the TCP inside on this axis for the whole horizon; outside
        # the box only motion back inwards is allowed.
        up = max((hi[axis] - p[axis]) / h, 0.0)
        down = min((lo[axis] - p[axis]) / h, 0.0)
        clipped = min(max(v[axis], down), up)
        if clipped != v[axis]:
            v[axis] = clipped
            if "workspace" not in reasons:
                reasons.append("workspace")
    a = limits.max_acceleration_m_s2 if acceleration is None else float(acceleration)
    if not math.isfinite(a) or a <= 0:
        raise LimitError(f"acceleration must be a positive number, got {acceleration!r}; nothing sent")
    if a > limits.max_acceleration_m_s2:
        a = limits.max_acceleration_m_s2
        reasons.append("acceleration")
    return VelocityCommand(velocity=v, acceleration=a, clipped_by=tuple(reasons))


def require_in_workspace(pose, limits: ArmLimits, device: str = "arm") -> None:
    p = np.asarray(pose, dtype=float).reshape(-1)
    if p.shape != (6,) or not np.all(np.isfinite(p)):
        raise LimitError(f"pose must be 6 finite numbers [x y z rx ry rz], got {pose!r}; nothing sent", device)
    if not limits.workspace.contains(p):
        raise LimitError(
            f"target {np.round(p[:3], 4).tolist()} m is outside the workspace box "
            f"{list(limits.workspace.min_m)}..{list(limits.workspace.max_m)}; nothing sent "
            "(widen arm.limits.workspace in the cell config only if the cell is clear there)",
            device,
        )
