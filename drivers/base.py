"""Abstract device roles of the cell: Arm, VacuumGripper, Camera.

Every device has the same life cycle: construct (no I/O), ``connect()``, use, ``disconnect()``;
or ``with device:``. A command on a device that is not connected raises ``NotConnectedError``.
Subclasses implement the underscored hooks; the public methods here do the checks that must
never differ between the real cell and the simulated one (connection state, clipping to the
limits, refusing stale frames).

Units: metres, seconds, radians. A pose is ``[x, y, z, rx, ry, rz]`` in the robot base frame,
the rotation as a rotation vector (as the UR controller reports it).
"""

from __future__ import annotations

import abc
import enum
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ihvs.drivers.errors import (  # noqa: F401  (re-exported: the errors belong to the interfaces)
    ConnectionLostError,
    DeviceError,
    EmergencyStopError,
    FrameTimeoutError,
    GripError,
    GripperFaultError,
    LateFrameError,
    LimitError,
    NotConnectedError,
    ObjectLostError,
    ProtectiveStopError,
    StaleFrameError,
    UnreachableError,
)
from ihvs.drivers.limits import ArmLimits, VelocityCommand, clip_velocity, require_in_workspace


class Device(abc.ABC):
    """Life cycle shared by every device. Constructors store configuration only."""

    def __init__(self, name: str):
        self.name = name
        self._connected = False

    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        if self._connected:
            return
        self._connect()
        self._connected = True

    def disconnect(self) -> None:
        if not self._connected:
            return
        try:
            self._disconnect()
        finally:
            self._connected = False

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.disconnect()

    def _require_connected(self) -> None:
        if not self._connected:
            raise NotConnectedError(
                f"{self.name} is not connected: call connect() first (or use it in a 'with' block)",
                self.name,
            )

    def health(self) -> dict:
        """What the device reports about itself, for ``ihvs doctor``. Never moves anything."""
        self._require_connected()
        return self._health()

    @abc.abstractmethod
    def _connect(self) -> None: ...

    @abc.abstractmethod
    def _disconnect(self) -> None: ...

    @abc.abstractmethod
    def _health(self) -> dict: ...


class Arm(Device):
    """A Cartesian arm with speedL semantics: a velocity command holds until replaced or stopped.

    ``speed_l`` clips the request to the configured speed and acceleration limits and to the
    workspace box and returns what was actually sent. ``move_l`` refuses targets outside the
    workspace. Every driver must stop the arm when it disconnects.
    """

    def __init__(self, name: str, limits: ArmLimits):
        super().__init__(name)
        self.limits = limits
        self._move_watch: Callable[[], None] | None = None  # the running move_l's watch

    def tcp_pose(self) -> np.ndarray:
        """Current TCP pose ``[x, y, z, rx, ry, rz]``."""
        self._require_connected()
        return np.asarray(self._tcp_pose(), dtype=float)

    def speed_l(self, velocity, acceleration: float | None = None) -> VelocityCommand:
        """Command TCP velocity ``[vx, vy, vz, wx, wy, wz]``; returns the command sent after clipping."""
        self._require_connected()
        command = clip_velocity(velocity, acceleration, self._tcp_pose(), self.limits)
        self._speed_l(command.velocity, command.acceleration)
        return command

    def stop(self) -> None:
        """Decelerate to standstill. Safe to call at any time, connected or not."""
        if self._connected:
            self._stop()

    def move_l(
        self, pose, speed: float | None = None, acceleration: float | None = None, watch: Callable[[], None] | None = None,
    ) -> None:
        """Blocking straight-line move to ``pose``; refuses a target outside the workspace.

        ``watch`` (e.g. the gripper's ``require_object`` while a product hangs on the pads) runs
        while the move goes on, as often as the driver polls the move, and once at the end; if
        it raises, the move is stopped and the error propagates."""
        self._require_connected()
        target = np.asarray(pose, dtype=float)
        require_in_workspace(target, self.limits, self.name)
        speed = min(speed or self.limits.move_speed, self.limits.move_speed)
        acceleration = min(acceleration or self.limits.move_acceleration, self.limits.move_acceleration)
        self._move_watch = watch
        try:
            self._move_l(target, speed, acceleration)
        finally:
            self._move_watch = None
        if watch is not None:
            watch()

    def _poll_move_watch(self) -> None:
        """Drivers call this from their move's wait loop; it runs the caller's watch, if any."""
        if self._move_watch is not None:
            self._move_watch()

    @abc.abstractmethod
    def _tcp_pose(self) -> np.ndarray: ...

    @abc.abstractmethod
    def _speed_l(self, velocity: np.ndarray, acceleration: float) -> None: ...

    @abc.abstractmethod
    def _stop(self) -> None: ...

    @abc.abstractmethod
    def _move_l(self, pose: np.ndarray, speed: float, acceleration: float) -> None: ...


class VacuumState(enum.IntEnum):
    """What the vacuum generator is doing (EPick gVAS)."""

    STANDBY = 0
    GRIPPING = 1
    PASSIVE_RELEASE = 2
    ACTIVE_RELEASE = 3


@dataclass(frozen=True)
class GripperStatus:
    """A decoded gripper status. ``pressure_kpa`` is relative to atmosphere (negative = vacuum)."""

    activated: bool
    object_detected: bool
    vacuum: VacuumState
    pressure_kpa: float
    fault: int = 0
    fault_text: str = ""


class VacuumGripper(Device):
    """A vacuum gripper: activate once, then grip and release."""

    def activate(self, timeout_s: float | None = None) -> GripperStatus:
        self._require_connected()
        return self._activate(timeout_s)

    def grip(self, timeout_s: float | None = None) -> GripperStatus:
        """Switch suction on and wait until an object is detected; raises ``GripError`` if none."""
        self._require_connected()
        return self._grip(timeout_s)

    def release(self, active: bool = False) -> GripperStatus:
        """Let go: passive (vent to atmosphere) or active (blow off)."""
        self._require_connected()
        return self._release(active)

    def status(self) -> GripperStatus:
        self._require_connected()
        return self._status()

    def require_object(self) -> GripperStatus:
        """Raise ``ObjectLostError`` unless an object is held right now."""
        status = self.status()
        if not status.object_detected:
            raise ObjectLostError(
                f"{self.name} lost the product (pressure {status.pressure_kpa:+.0f} kPa): "
                "the arm is stopped; check the pads and the product before resuming",
                self.name,
            )
        return status

    @abc.abstractmethod
    def _activate(self, timeout_s: float | None) -> GripperStatus: ...

    @abc.abstractmethod
    def _grip(self, timeout_s: float | None) -> GripperStatus: ...

    @abc.abstractmethod
    def _release(self, active: bool) -> GripperStatus: ...

    @abc.abstractmethod
    def _status(self) -> GripperStatus: ...


@dataclass(frozen=True)
class ColorMode:
    width: int
    height: int
    fps: int

    @property
    def key(self) -> str:
        return f"{self.width}x{self.height}"


@dataclass(frozen=True)
class Frame:
    """One colour frame. ``timestamp_s`` is the device's clock; ``frame_number`` only grows."""

    image: np.ndarray = field(repr=False)  # H x W x 3, uint8, RGB
    timestamp_s: float
    frame_number: int
    serial: str


class Camera(Device):
    """A colour camera read with a timeout. A frame not newer than the last one is refused."""

    def __init__(self, name: str, serial: str, color_mode: ColorMode):
        super().__init__(name)
        self.serial = serial
        self.color_mode = color_mode
        self._last_frame_number: int | None = None

    def read(self, timeout_s: float = 1.0) -> Frame:
        """Block until a new frame arrives; ``FrameTimeoutError`` if none within ``timeout_s``."""
        self._require_connected()
        frame = self._read(timeout_s)
        if self._last_frame_number is not None and frame.frame_number <= self._last_frame_number:
            raise StaleFrameError(
                f"{self.name} (serial {self.serial}) delivered frame {frame.frame_number} again "
                f"after frame {self._last_frame_number}: the stream is frozen or replaying",
                self.name,
            )
        self._last_frame_number = frame.frame_number
        return frame

    def disconnect(self) -> None:
        super().disconnect()
        self._last_frame_number = None

    @abc.abstractmethod
    def _read(self, timeout_s: float) -> Frame: ...
