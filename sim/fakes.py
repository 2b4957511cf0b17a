"""The device interfaces implemented on the simulated world: ``type: sim`` in a cell config.

All sim devices of a cell share one SimWorld (built on first use) and its clock, so that a
camera waiting for a frame, a blocking move and the control loop's sleep all advance the same
simulated time. The checks the real drivers make (clipping, stale frames, protective stop,
object lost) happen here the same way, through the same base classes.
"""

from __future__ import annotations

import math

import numpy as np

from ihvs.drivers.base import (
    Arm,
    Camera,
    ColorMode,
    ConnectionLostError,
    Frame,
    FrameTimeoutError,
    GripError,
    GripperFaultError,
    GripperStatus,
    LimitError,
    ProtectiveStopError,
    VacuumGripper,
    VacuumState,
)
from ihvs.sim.config import SimArmConfig, SimCameraConfig, SimGripperConfig
from ihvs.sim.world import SimWorld

SETTLE_TOLERANCE_M = 0.00005  # a move is done when the TCP is this close to its target
SETTLE_TIMEOUT_S = 0.5
RELEASE_TIME_S = 0.05  # vent time of a passive release
WORKSPACE_CHECK_STEPS = 10  # 50 Hz, as the real driver's monitor thread
MOVE_WATCH_S = 0.05  # a move's watch (the held product, say) runs this often, as the real driver's poll


def shared_world(context) -> SimWorld:
    world = context.shared("sim-world", lambda: SimWorld(context.cell, context.product))
    if context.clock is None:
        context.clock = SimClock(world)
    return world


class SimClock:
    """Simulated time: sleeping advances the physics. In realtime mode the physics is held back
    to the wall clock and ``now()`` is wall time, so that time spent computing shows up as slip,
    as it would on the real cell."""

    def __init__(self, world: SimWorld):
        self.world = world

    def now(self) -> float:
        if self.world.config.realtime:
            return max(self.world.time, self.world.wall_time())
        return self.world.time

    def sleep_until(self, t: float) -> None:
        self.world.advance_to(t)


class SimArm(Arm):
    def __init__(self, name: str, config: SimArmConfig, world: SimWorld):
        super().__init__(name, config.limits)
        self.world = world
        self._outside_stop = False
        world.add_step_hook(WORKSPACE_CHECK_STEPS, self._watch_workspace)

    @classmethod
    def from_config(cls, config: SimArmConfig, name: str, context) -> "SimArm":
        return cls(name, config, shared_world(context))

    def _connect(self) -> None:
        self.world.controller.stop()

    def _disconnect(self) -> None:
        self.world.controller.stop()

    def _health(self) -> dict:
        return {
            "mode": "simulated UR3e",
            "tcp_pose": np.round(self.world.tcp_pose(), 5).tolist(),
            "protective_stop": self.world.controller.protective_stop,
            "time_s": round(self.world.time, 3),
        }

    def _check(self) -> None:
        if self.world.faults.arm_fault(self.world.time) == "connection_lost":
            self._lose_connection()
        if self.world.controller.protective_stop:
            raise ProtectiveStopError(
                f"{self.name} is in protective stop (the TCP was blocked or left its path); "
                "clear it on the pendant after checking the cell",
                self.name,
            )

    def _lose_connection(self) -> None:
        # The controller's watchdog stops the arm when we fall silent; we only see the silence.
        self.world.controller.stop()
        raise ConnectionLostError(
            f"{self.name} stopped answering (injected: connection lost); the controller's watchdog "
            "stopped the arm: check the network cable and the controller, then reconnect",
            self.name,
        )

    def _tcp_pose(self) -> np.ndarray:
        if self.world.faults.arm_fault(self.world.time) == "connection_lost":
            self._lose_connection()
        return self.world.tcp_pose()

    def _speed_l(self, velocity: np.ndarray, acceleration: float) -> None:
        fault = self.world.faults.command_fault(self.world.time)
        if fault == "protective_stop":
            self.world.controller.trip()
        self._check()
        self._outside_stop = False
        self.world.controller.speed(velocity, acceleration)

    def _stop(self) -> None:
        self.world.controller.stop()

    def _move_l(self, pose: np.ndarray, speed: float, acceleration: float) -> None:
        fault = self.world.faults.move_started(self.world.time)
        if fault == "protective_stop":
            self.world.controller.trip()
        elif fault == "connection_lost":
            self._lose_connection()
        self._check()
        controller = self.world.controller
        controller.move(pose, speed, acceleration)
        duration = controller.segment.duration if controller.segment else 0.0
        try:
            self._advance_watching(lambda: not controller.moving or controller.protective_stop, duration + 1.0)
            self._check()
            settled = self._advance_watching(
                lambda: float(np.linalg.norm(self.world.tcp_pose()[:3] - pose[:3])) < SETTLE_TOLERANCE_M or controller.protective_stop,
                SETTLE_TIMEOUT_S,
            )
            self._check()
        except BaseException:
            controller.stop()  # as the real driver: a move is stopped on every way out
            raise
        if not settled:
            raise LimitError(f"{self.name} did not reach {np.round(pose[:3], 4).tolist()} (out of reach?)", self.name)

    def _advance_watching(self, done, timeout_s: float) -> bool:
        """Advance until ``done()`` or the timeout, running the move's watch every MOVE_WATCH_S."""
        end = self.world.time + timeout_s
        while True:
            if self.world.advance_until(done, min(MOVE_WATCH_S, max(end - self.world.time, 0.0))):
                return True
            if self.world.time >= end - 0.5 * self.world.dt:
                return False
            self._poll_move_watch()

    def _watch_workspace(self) -> None:
        """Stop a held speed command at the workspace box, as the real driver's monitor does."""
        controller = self.world.controller
        if controller.segment is None and np.any(controller.target[:3]):
            if not self.limits.workspace.contains(self.world.tcp_pose(), margin=0.001):
                controller.stop()
                self._outside_stop = True


class SimVacuumGripper(VacuumGripper):
    def __init__(self, name: str, config: SimGripperConfig, world: SimWorld):
        super().__init__(name)
        self.config = config
        self.world = world
        self._activated = False

    @classmethod
    def from_config(cls, config: SimGripperConfig, name: str, context) -> "SimVacuumGripper":
        return cls(name, config, shared_world(context))

    def _connect(self) -> None:
        pass

    def _disconnect(self) -> None:
        # Suction stays as it is: letting go of a held product on disconnect would drop it.
        pass

    def _health(self) -> dict:
        status = self._status()
        return {"activated": status.activated, "object_detected": status.object_detected, "vacuum": status.vacuum.name, "pressure_kpa": status.pressure_kpa}

    def _activate(self, timeout_s: float | None) -> GripperStatus:
        self.world.advance_to(self.world.time + self.config.activation_time_s)
        self._activated = True
        return self._status()

    def _require_activated(self) -> None:
        if not self._activated:
            raise GripperFaultError(f"{self.name}: not activated (fault 7): call activate() first", self.name, code=7)

    def _grip(self, timeout_s: float | None) -> GripperStatus:
        self._require_activated()
        vacuum = self.world.vacuum
        vacuum.suction_on()
        timeout = self.config.grip_timeout_s if timeout_s is None else timeout_s
        if not self.world.advance_until(lambda: vacuum.object_detected, timeout):
            raise GripError(
                f"{self.name}: no object detected within {timeout:.1f} s of suction (pads not on a product?)",
                self.name,
            )
        return self._status()

    def _release(self, active: bool) -> GripperStatus:
        self._require_activated()
        self.world.vacuum.release(active)
        self.world.advance_to(self.world.time + RELEASE_TIME_S)
        return self._status()

    def _status(self) -> GripperStatus:
        vacuum = self.world.vacuum
        return GripperStatus(
            activated=self._activated,
            object_detected=vacuum.object_detected,
            vacuum=vacuum.state if self._activated else VacuumState.STANDBY,
            pressure_kpa=vacuum.pressure_kpa,
        )


class SimCamera(Camera):
    """Frames exist at the camera's frame rate; a read returns the newest one, waiting (in
    simulated time) for the next if the newest was already read."""

    def __init__(self, name: str, config: SimCameraConfig, role: str, world: SimWorld):
        super().__init__(name, config.serial, ColorMode(config.width, config.height, config.fps))
        self.config = config
        self.role = role
        self.world = world
        self._last_frame: Frame | None = None

    @classmethod
    def from_config(cls, config: SimCameraConfig, name: str, context) -> "SimCamera":
        role = next(r for r in ("hand", "inhand") if getattr(context.cell.cameras, r).serial == config.serial)
        return cls(name, config, role, shared_world(context))

    def _connect(self) -> None:
        self._last_frame = None

    def _disconnect(self) -> None:
        pass

    def _health(self) -> dict:
        mode = self.color_mode
        return {"serial": self.serial, "mode": f"{mode.width}x{mode.height}@{mode.fps}", "simulated": True}

    def _read(self, timeout_s: float) -> Frame:
        fault = self.world.faults.camera_fault(self.role, self.world.time, has_frame=self._last_frame is not None)
        if fault is None:
            frame = self._next_frame(timeout_s)
        elif fault.kind == "camera_freeze":
            return self._last_frame  # the same frame again: the base class must refuse it
        elif fault.kind == "camera_dead":
            self.world.advance_to(self.world.time + timeout_s)
            raise FrameTimeoutError(f"{self.name} (serial {self.serial}): no frame within {timeout_s:.2f} s", self.name)
        elif fault.kind == "camera_drop":
            self._skip_frame()
            frame = self._next_frame(timeout_s)
        elif fault.kind == "camera_late":
            frame = self._next_frame(timeout_s)
            self.world.advance_to(self.world.time + fault.late_s)  # delivered late_s after capture
        else:
            frame = self._next_frame(timeout_s)
        self._last_frame = frame
        return frame

    def _skip_frame(self) -> None:
        """Let one frame pass unread (it is lost on the way)."""
        fps = self.color_mode.fps
        number = math.floor(self.world.time * fps + 1e-9)
        last = self._last_frame_number if self._last_frame_number is not None else number - 1
        # The frame that would come next (the newest unread, or the one after the last read) is lost.
        self.world.advance_to((max(number, last + 1) + 1) / fps + self.world.dt)

    def _next_frame(self, timeout_s: float) -> Frame:
        fps = self.color_mode.fps
        number = math.floor(self.world.time * fps + 1e-9)
        if self._last_frame_number is not None and number <= self._last_frame_number:
            due = (self._last_frame_number + 1) / fps
            if due - self.world.time > timeout_s:
                self.world.advance_to(self.world.time + timeout_s)
                raise FrameTimeoutError(f"{self.name} (serial {self.serial}): no frame within {timeout_s:.2f} s", self.name)
            self.world.advance_to(due)
            number = self._last_frame_number + 1
        return Frame(image=self.world.render(self.role), timestamp_s=number / fps, frame_number=number, serial=self.serial)
