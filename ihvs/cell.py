"""A cell: the arm, the gripper, both cameras and the clock, built from a cell config.

    with open_cell(cell_config, product_config) as cell:
        frame = cell.cameras["hand"].read()

Entering connects every device; leaving stops the arm first and then disconnects everything,
on every exit path (return, exception, Ctrl-C).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Callable

from ihvs.clock import Clock, WallClock
from ihvs.config import CAMERA_ROLES, CellConfig, ProductConfig
from ihvs.drivers.base import Arm, Camera, VacuumGripper
from ihvs.drivers.registry import ARMS, CAMERAS, GRIPPERS, device_class

log = logging.getLogger(__name__)


@dataclass
class BuildContext:
    """What device factories may share: the configs, the clock, and shared back ends (the
    simulated world all sim devices live in)."""

    cell: CellConfig
    product: ProductConfig | None
    clock: Clock | None = None
    resources: dict[str, Any] = field(default_factory=dict)

    def shared(self, key: str, make: Callable[[], Any]) -> Any:
        if key not in self.resources:
            self.resources[key] = make()
        return self.resources[key]


@dataclass(frozen=True)
class Incident:
    """A fault the cell recovered from by a retry (the arm was stopped first), for logs and reports."""

    time_s: float  # the cell's clock
    error: str  # the error's type name
    message: str
    action: str  # what was done about it


class Cell:
    def __init__(self, arm: Arm, gripper: VacuumGripper, cameras: dict[str, Camera], clock: Clock, context: BuildContext):
        self.arm = arm
        self.gripper = gripper
        self.cameras = cameras
        self.clock = clock
        self.config = context.cell
        self.product = context.product
        self._context = context
        self.incidents: list[Incident] = []

    def note(self, error: BaseException, action: str) -> None:
        """Record (and log) a fault that a retry is about to handle."""
        self.incidents.append(Incident(self.clock.now(), type(error).__name__, str(error), action))
        log.warning("%s: %s; %s", type(error).__name__, error, action)

    @property
    def devices(self) -> list:
        return [self.arm, self.gripper, *self.cameras.values()]

    @property
    def simulation(self):
        """The simulated world behind the sim devices, or None on the real cell. For evaluation
        and scene resets only: control code never reads ground truth."""
        return self._context.resources.get("sim-world")

    def connect(self) -> None:
        done = []
        try:
            for device in self.devices:
                device.connect()
                done.append(device)
        except BaseException:
            for device in reversed(done):
                _quietly(device.disconnect)
            raise

    def disconnect(self) -> None:
        # Stop before anything else: a disconnect does not stop a UR arm by itself.
        _quietly(self.arm.stop)
        for device in reversed(self.devices):
            _quietly(device.disconnect)

    def __enter__(self) -> "Cell":
        self.connect()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.disconnect()


def _quietly(action: Callable[[], Any]) -> None:
    """Run a shutdown step; log its failure and carry on, so one failing device does not keep
    the others connected (the error that caused the shutdown is the one that propagates)."""
    try:
        action()
    except Exception as exc:  # noqa: BLE001
        log.warning("during shutdown, %s failed: %s", getattr(action, "__qualname__", action), exc)


def open_cell(cell: CellConfig, product: ProductConfig | None = None) -> Cell:
    """Build (not connect) every device of the cell."""
    context = BuildContext(cell, product)
    arm = device_class(ARMS, cell.arm.type).from_config(cell.arm, "arm", context)
    gripper = device_class(GRIPPERS, cell.gripper.type).from_config(cell.gripper, "gripper", context)
    cameras = {
        role: device_class(CAMERAS, getattr(cell.cameras, role).type).from_config(
            getattr(cell.cameras, role), f"{role} camera", context
        )
        for role in CAMERA_ROLES
    }
    return Cell(arm, gripper, cameras, context.clock or WallClock(), context)
