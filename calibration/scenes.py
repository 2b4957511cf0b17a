"""Setting up the views a calibration needs, and moving the arm to them slowly and safely.

A calibration asks for scenes like "two products in the box, a third held 10 mm off its centre".
On the simulated cell the world is reset to that scene; on the real cell the operator is told
what to set up and confirms at the terminal. Either way the arm then goes to its pose through
the ``Arm`` interface, so the same procedure runs on both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ihvs.config import ProductConfig, pose
from ihvs.drivers.base import Arm
from ihvs.errors import ConfigError

CALIBRATION_SPEED_M_S = 0.02  # slow: an operator may stand at the cell while it calibrates
START_SPREAD_MM = 10.0  # how far off the goal the arm starts a servo run (the random walk's reach)
# The arm counts as still once its TCP creeps less than STILL_M per poll: it then rests within
# about 0.01 mm of where it stops, a hundredth of the 1 mm the stage check compares with. After
# SETTLE_POLLS polls the frame is taken anyway.
STILL_M = 5e-7
SETTLE_POLL_S = 1.0 / 30.0
SETTLE_POLLS = 45


@dataclass(frozen=True)
class Scene:
    """``filled`` products in slots 0..filled-1 and, if ``held``, the next one held by the pads
    ``offset_mm`` from its centre along its long axis (robot +Y)."""

    filled: int
    held: bool
    offset_mm: float = 0.0
    at_supply: bool = False  # another product waits at the supply (the sim always puts one there)

    def describe(self) -> str:
        slots = "slot 0" if self.filled == 1 else f"slots 0..{self.filled - 1}"
        box = f"{self.filled} product{'s' if self.filled != 1 else ''} in the box ({slots})" if self.filled else "an empty box"
        if self.at_supply:
            box += "; one product waiting at the supply"
        if not self.held:
            return f"{box}; nothing in the hand"
        where = "at its centre" if self.offset_mm == 0 else f"{abs(self.offset_mm):.0f} mm toward robot {'+' if self.offset_mm > 0 else '-'}Y from its centre"
        return f"{box}; one more product held with the pads {where}"


class SimStager:
    """Resets the simulated world to the scene (what a worker does by hand on the real cell)."""

    def __init__(self, world):
        self.world = world

    def prepare(self, scene: Scene) -> None:
        self.world.reset_scene(filled=scene.filled, held=scene.held, held_offset_mm=scene.offset_mm)


class OperatorStager:
    """Tells the operator what to set up and waits for confirmation."""

    def __init__(self, ask: Callable[[str], str] = input, say: Callable[[str], None] = print):
        self.ask, self.say = ask, say
        self._last: Scene | None = None

    def prepare(self, scene: Scene) -> None:
        if scene == self._last:
            return
        self.say(f"Set up the cell: {scene.describe()}. Keep clear of the arm: it moves on its own next.")
        try:
            self.ask("Press Enter when ready (Ctrl-C stops). ")
        except EOFError:
            raise ConfigError("calibrating the real cell needs an operator at the terminal to set up each view") from None
        self._last = scene

    def confirm(self, text: str) -> None:
        """Say ``text`` and wait for Enter before the arm moves."""
        self.say(text)
        try:
            self.ask("Press Enter to start (Ctrl-C stops). ")
        except EOFError:
            raise ConfigError("the check moves the real arm: it needs an operator at the terminal to confirm") from None


def stager_for(cell) -> SimStager | OperatorStager:
    return SimStager(cell.simulation) if cell.simulation is not None else OperatorStager()


Taught = dict[int, tuple[float, float]]  # stage -> goal X, Y (m) an operator taught on the real cell


def goal_pose(product: ProductConfig, stage: int, offset_mm: float = 0.0, taught: Taught | None = None) -> np.ndarray:
    """Where the TCP ends when placing into slot ``stage`` with the given suction offset, at
    servo height: from the product config's box layout, unless the operator taught that stage."""
    xy = np.array(taught[stage], float) if taught and stage in taught else product.slot_xy(stage)
    return pose(xy + (0.0, offset_mm / 1000.0), product.servo_z_m)


def go_to(arm: Arm, target, speed: float = CALIBRATION_SPEED_M_S) -> None:
    """Lift, traverse, then descend to ``target``, so a move never sweeps low across the box.
    Stops the arm on any error."""
    target = np.asarray(target, float)
    current = arm.tcp_pose()
    top = max(current[2], target[2])
    try:
        for waypoint in ((*current[:2], top), (*target[:2], top)):
            if np.linalg.norm(np.asarray(waypoint) - arm.tcp_pose()[:3]) > 1e-3:
                arm.move_l(np.concatenate([waypoint, target[3:]]), speed=speed)
        arm.move_l(target, speed=speed)  # always: the arm may rest a tenth of a mm off it
    except BaseException:
        arm.stop()
        raise


def read_at(cell, role: str, target, speed: float = CALIBRATION_SPEED_M_S) -> tuple[np.ndarray, np.ndarray]:
    """Go to ``target``, wait until the arm is still, and return a frame of camera ``role`` taken
    there with the TCP pose it was taken at."""
    arm, camera, clock = cell.arm, cell.cameras[role], cell.clock
    timeout = cell.config.control.frame_timeout_s
    go_to(arm, target, speed)
    before = arm.tcp_pose()
    for _ in range(SETTLE_POLLS):
        clock.sleep_until(clock.now() + SETTLE_POLL_S)
        after = arm.tcp_pose()
        if np.linalg.norm(after[:3] - before[:3]) < STILL_M:
            break
        before = after
    camera.read(timeout)  # may be one exposed before the arm came to rest
    frame = camera.read(timeout)
    return frame.image, arm.tcp_pose()


def offset(target, dx_mm: float = 0.0, dy_mm: float = 0.0) -> np.ndarray:
    moved = np.array(target, float)
    moved[:2] += (dx_mm / 1000.0, dy_mm / 1000.0)
    return moved
