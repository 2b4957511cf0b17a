"""UR3e over RTDE (``ur_rtde``): the ``Arm`` the real cell runs on.

    arm = UR3eRTDEArm.from_config(cell.arm, "arm", context)
    with arm:                               # speedStop, stopScript and disconnect on every exit
        sent = arm.speed_l([0.01, 0, 0, 0, 0, 0])   # clipped to the limits and the workspace box
        arm.move_l(target_pose)             # returns when the move is done

speedL returns at once and the controller keeps applying the last velocity until told otherwise,
also when this process dies; ``disconnect()`` of ur_rtde does not stop the arm. So the driver
sets the RTDE watchdog (the controller stops the program when we fall silent) and stops the arm
itself on every exit path: ``disconnect``/``with``, exceptions, SIGINT/SIGTERM, interpreter exit.
A background monitor kicks the watchdog and watches the receive clock, the safety state and the
workspace box; what it finds is raised on the next call.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable, Literal

import numpy as np
from pydantic import Field

from ihvs.drivers.base import Arm
from ihvs.drivers.errors import (
    ConnectionLostError,
    DeviceError,
    DeviceTimeoutError,
    EmergencyStopError,
    ProtectiveStopError,
    UnreachableError,
)
from ihvs.drivers.exit_guard import ExitGuard
from ihvs.drivers.limits import ArmLimits
from ihvs.drivers.sdk import require
from ihvs.drivers.threads import call_with_timeout
from ihvs.schema import StrictModel

log = logging.getLogger(__name__)

ROBOT_MODES = {
    -1: "NO_CONTROLLER", 0: "DISCONNECTED", 1: "CONFIRM_SAFETY", 2: "BOOTING", 3: "POWER_OFF", 4: "POWER_ON",
    5: "IDLE", 6: "BACKDRIVE", 7: "RUNNING", 8: "UPDATING_FIRMWARE",
}
SAFETY_MODES = {
    1: "NORMAL", 2: "REDUCED", 3: "PROTECTIVE_STOP", 4: "RECOVERY", 5: "SAFEGUARD_STOP", 6: "SYSTEM_EMERGENCY_STOP",
    7: "ROBOT_EMERGENCY_STOP", 8: "VIOLATION", 9: "FAULT", 10: "VALIDATE_JOINT_ID", 11: "UNDEFINED_SAFETY_MODE",
    12: "AUTOMATIC_MODE_SAFEGUARD_STOP", 13: "SYSTEM_THREE_POSITION_ENABLING_STOP",
}
ROBOT_MODE_RUNNING = 7
_MOVE_POLL_S = 0.01
# The caller's watch during a move (a gripper status read over Modbus, say) runs at 20 Hz: well
# inside a control period, and light on the RS-485 link.
_MOVE_WATCH_S = 0.05
_MOVE_MARGIN_S = 2.0
_POSE_REACHED_M = 0.001


class UR3eRTDEConfig(StrictModel):
    """``arm: {type: ur3e_rtde, host: ...}``: where the controller is, its rates, and the limits."""

    type: Literal["ur3e_rtde"]
    host: str = Field(min_length=1)
    # RTDE control frequency; the e-series runs its controller at 500 Hz.
    frequency_hz: float = Field(500.0, gt=0, le=500.0)
    # The controller stops the arm if we fall silent for longer than 1/watchdog_hz.
    watchdog_hz: float = Field(10.0, ge=1.0, le=500.0)
    connect_timeout_s: float = Field(5.0, gt=0, le=60.0)
    # The receive interface streams at 500 Hz; a clock that stands still this long means its
    # socket is dead and the values are cached, not measured.
    receive_timeout_s: float = Field(0.2, gt=0, le=5.0)
    limits: ArmLimits


def _mode(table: dict[int, str], value: int) -> str:
    return f"{value} {table.get(value, 'UNKNOWN')}"


class UR3eRTDEArm(Arm):
    """A UR3e driven through ``ur_rtde``. The constructor stores the config only.

    ``control_factory(host, frequency)`` and ``receive_factory(host, frequency)`` build the
    RTDE control and receive objects; they default to ``rtde_control.RTDEControlInterface`` and
    ``rtde_receive.RTDEReceiveInterface`` (imported on connect).
    """

    def __init__(
        self,
        name: str,
        config: UR3eRTDEConfig,
        control_factory: Callable | None = None,
        receive_factory: Callable | None = None,
    ):
        super().__init__(name, config.limits)
        self.config = config
        self._control_factory = control_factory
        self._receive_factory = receive_factory
        self._control = None
        self._receive = None
        # Re-entrant: a signal handler runs on the main thread and may interrupt a holder of it.
        self._lock = threading.RLock()
        self._stop_monitor = threading.Event()
        self._monitor: threading.Thread | None = None
        self._fault: tuple[type[DeviceError], str] | None = None
        self._speed_active = False
        self._moving = False
        self._last_stamp: float | None = None
        self._stamp_moved_at = 0.0
        self._exit_guard = ExitGuard(name, halt=self._halt_quietly, at_exit=self.disconnect)
        self.workspace_stops = 0  # times the monitor stopped a speed command at the box

    @classmethod
    def from_config(cls, config: UR3eRTDEConfig, name: str, context) -> "UR3eRTDEArm":
        return cls(name, config)

    # ----------------------------------------------------------------- connect
    def _connect(self) -> None:
        receive, control = self._construct()
        self._control, self._receive = control, receive
        try:
            if not control.isProgramRunning():
                raise UnreachableError(
                    f"{self.name}: connected to {self.config.host} but the RTDE control script is not running: "
                    "put the teach pendant in Remote Control mode and stop any program running there",
                    self.name,
                )
            if not control.setWatchdog(self.config.watchdog_hz):
                raise UnreachableError(f"{self.name}: the controller at {self.config.host} refused setWatchdog", self.name)
            self._fault = None
            self._last_stamp = receive.getTimestamp()
            self._stamp_moved_at = time.monotonic()
            self._stop_monitor.clear()
            self._monitor = threading.Thread(target=self._watch, name=f"{self.name} RTDE monitor", daemon=True)
            self._monitor.start()
            self._exit_guard.arm()
        except BaseException:
            self._teardown()
            raise

    def _construct(self):
        """Receive first (it can describe the robot when control fails), then control. Their
        constructors block on TCP with no timeout of their own, so they run under one."""
        control_factory, receive_factory = self._factories()
        host, frequency = self.config.host, self.config.frequency_hz

        def build():
            try:
                receive = receive_factory(host, frequency)
            except RuntimeError as exc:
                raise UnreachableError(
                    f"{self.name}: cannot reach the UR controller at {host} over RTDE (port 30004): {exc}. Check the "
                    "network cable, that this PC is on the controller's subnet and that the controller has booted",
                    self.name,
                ) from None
            try:
                return receive, control_factory(host, frequency)
            except RuntimeError as exc:
                state = self._describe(receive)
                _quietly(receive.disconnect)
                raise UnreachableError(
                    f"{self.name}: the UR controller at {host} answers but its RTDE control script could not be "
                    f"started: {exc}. {state}. Check that the teach pendant is in Remote Control mode, the arm is "
                    "powered on with brakes released, and no other program or ur_rtde client is using it",
                    self.name,
                ) from None
            except BaseException:
                _quietly(receive.disconnect)
                raise

        def close_late(pair):
            for obj in reversed(pair):
                _quietly(obj.disconnect)

        try:
            return call_with_timeout(build, self.config.connect_timeout_s, close_late, f"{self.name} connect")
        except TimeoutError:
            raise UnreachableError(
                f"{self.name}: no answer from the UR controller at {host} within {self.config.connect_timeout_s} s: "
                "check the address, the cable and that it is powered",
                self.name,
            ) from None

    def _factories(self):
        control_factory, receive_factory = self._control_factory, self._receive_factory
        if control_factory is None:
            control_factory = require("rtde_control", self.name, "ur-rtde").RTDEControlInterface
        if receive_factory is None:
            receive_factory = require("rtde_receive", self.name, "ur-rtde").RTDEReceiveInterface
        return control_factory, receive_factory

    def _describe(self, receive) -> str:
        try:
            return (
                f"robot mode {_mode(ROBOT_MODES, receive.getRobotMode())}, "
                f"safety mode {_mode(SAFETY_MODES, receive.getSafetyMode())}"
            )
        except RuntimeError:
            return "robot and safety mode unknown"

    # ----------------------------------------------------------------- disconnect
    def _disconnect(self) -> None:
        self._teardown()

    def _teardown(self) -> None:
        """Stop, then stop the script, then close: run on every way out, never raises."""
        self._halt_quietly()
        self._stop_monitor.set()
        if self._monitor is not None and self._monitor is not threading.current_thread():
            self._monitor.join(timeout=2.0)
        self._monitor = None
        self._exit_guard.disarm()
        with self._lock:
            if self._control is not None:
                _quietly(self._control.stopScript)
                _quietly(self._control.disconnect)
            if self._receive is not None:
                _quietly(self._receive.disconnect)
            self._control = self._receive = None
            self._speed_active = self._moving = False

    # ----------------------------------------------------------------- the monitor
    def _watch(self) -> None:
        # Kick at twice the watchdog's minimum rate so one late tick does not trip it.
        period = 1.0 / (2.0 * self.config.watchdog_hz)
        while not self._stop_monitor.wait(period):
            try:
                self._tick()
            except Exception as exc:  # noqa: BLE001  (the monitor must report, not die)
                self._latch(ConnectionLostError, f"{self.name}: lost the RTDE connection to {self.config.host}: {exc}")

    def _tick(self) -> None:
        with self._lock:
            if self._fault is not None and issubclass(self._fault[0], ConnectionLostError):
                return  # stop kicking: the controller's watchdog then stops the program by itself
            receive, control = self._receive, self._control
            if receive is None or control is None:
                return
            if self._check_safety():
                return
            if not self._check_fresh():
                return
            if self._speed_active and not self.limits.workspace.contains(receive.getActualTCPPose()):
                self._halt_quietly()
                self.workspace_stops += 1
                log.warning("%s: the TCP left the workspace box under a speed command: stopped", self.name)
            if not control.kickWatchdog():
                if not control.isProgramRunning():
                    self._latch(ConnectionLostError, f"{self.name}: the RTDE control script on {self.config.host} stopped")

    def _check_safety(self) -> bool:
        """Latch an emergency or protective stop; True if one is active."""
        receive = self._receive
        if receive.isEmergencyStopped():
            self._latch(
                EmergencyStopError,
                f"{self.name}: emergency stop pressed: release it and reset on the teach pendant, then reconnect",
            )
            return True
        if receive.isProtectiveStopped():
            self._latch(
                ProtectiveStopError,
                f"{self.name}: protective stop (collision, force limit or tracking error; safety mode "
                f"{_mode(SAFETY_MODES, receive.getSafetyMode())}): clear the cause, unlock on the teach "
                "pendant, then reconnect",
            )
            return True
        return False

    def _check_fresh(self) -> bool:
        """False (and latched as lost) if the receive clock stopped advancing."""
        receive = self._receive
        now = time.monotonic()
        if not receive.isConnected():
            self._latch(ConnectionLostError, f"{self.name}: the RTDE receive interface to {self.config.host} disconnected")
            return False
        stamp = receive.getTimestamp()
        if stamp != self._last_stamp:
            self._last_stamp, self._stamp_moved_at = stamp, now
            return True
        still = now - self._stamp_moved_at
        if still > self.config.receive_timeout_s:
            self._latch(
                ConnectionLostError,
                f"{self.name}: the controller clock from {self.config.host} stood at {stamp:.3f} s for {still:.2f} s: "
                "the receive data are stale, not trusted; the arm was stopped. Check the network, then reconnect",
            )
            return False
        return True

    def _latch(self, kind: type[DeviceError], message: str) -> None:
        """Remember the first fault (raised on every later call) and stop the arm once."""
        with self._lock:
            if self._fault is not None:
                return
            self._fault = (kind, message)
            log.error("%s", message)
            self._halt_quietly()

    def _raise_if_faulted(self) -> None:
        if self._fault is not None:
            kind, message = self._fault
            raise kind(message, self.name)

    # ----------------------------------------------------------------- stopping
    def _halt_quietly(self) -> None:
        """speedStop (and stopL during a move), for exit paths: never raises."""
        got = self._lock.acquire(timeout=1.0)
        try:
            control = self._control
            if control is None:
                return
            if self._moving:
                _quietly(control.stopL)
            _quietly(control.speedStop)
            self._speed_active = False
        finally:
            if got:
                self._lock.release()

    def _stop(self) -> None:
        with self._lock:
            self._speed_active = False
            try:
                ok = self._control.speedStop()
            except RuntimeError as exc:
                ok, why = False, str(exc)
            else:
                why = "the controller refused it"
            if ok or (self._fault is not None and issubclass(self._fault[0], ProtectiveStopError)):
                return  # in a protective or emergency stop the arm already stands
            self._latch(ConnectionLostError, f"{self.name}: speedStop could not be delivered ({why})")
            raise ConnectionLostError(
                f"{self.name}: speedStop could not be delivered ({why}); the monitor stopped kicking the watchdog, "
                f"so the controller stops the arm within {1 / self.config.watchdog_hz:.2f} s",
                self.name,
            )

    def _refused(self, command: str, why: str = "") -> DeviceError:
        """The right error for a command the controller did not take."""
        receive, control = self._receive, self._control
        try:
            self._check_safety()
            if not control.isProgramRunning():
                self._latch(ConnectionLostError, f"{self.name}: {command}: the RTDE control script is not running")
        except RuntimeError as exc:
            self._latch(ConnectionLostError, f"{self.name}: {command}: lost the RTDE connection: {exc}")
        if self._fault is not None:
            kind, message = self._fault
            return kind(message, self.name)
        return DeviceError(f"{self.name}: the controller refused {command}{': ' + why if why else ''} ({self._describe(receive)})", self.name)

    # ----------------------------------------------------------------- motion
    def _tcp_pose(self) -> np.ndarray:
        with self._lock:
            self._raise_if_faulted()
            self._check_fresh()
            self._raise_if_faulted()
            return np.asarray(self._receive.getActualTCPPose(), dtype=float)

    def _speed_l(self, velocity: np.ndarray, acceleration: float) -> None:
        with self._lock:
            self._raise_if_faulted()
            try:
                ok = self._control.speedL([float(v) for v in velocity], float(acceleration), 0.0)
            except RuntimeError as exc:
                self._halt_quietly()
                raise self._refused("speedL", str(exc)) from None
            except BaseException:
                self._halt_quietly()
                raise
            if not ok:
                self._halt_quietly()
                raise self._refused("speedL")
            self._speed_active = bool(np.any(np.asarray(velocity) != 0.0))

    def _move_l(self, pose: np.ndarray, speed: float, acceleration: float) -> None:
        """Blocking for the caller, asynchronous on the controller: a blocking ``moveL`` would keep
        the control script busy, so no watchdog kick could reach it and the watchdog would stop the
        move halfway, and Ctrl-C would only be seen after the move. So: start the move, keep
        kicking and monitoring, stop it on any way out."""
        target = [float(v) for v in pose]
        with self._lock:
            self._raise_if_faulted()
            if self._speed_active:
                self._halt_quietly()  # a speed command must not hold under the move
            control = self._control
            start = np.asarray(self._receive.getActualTCPPose(), dtype=float)
            before = control.getAsyncOperationProgressEx().operationId()
            self._moving = True
            try:
                ok = control.moveL(target, float(speed), float(acceleration), True)
            except RuntimeError as exc:
                self._halt_quietly()
                self._moving = False
                raise self._refused("moveL", str(exc)) from None
            if not ok:
                self._halt_quietly()
                self._moving = False
                raise self._refused("moveL")
        distance = float(np.linalg.norm(np.asarray(target[:3]) - start[:3]))
        budget = 1.5 * (distance / speed + 2.0 * speed / acceleration) + _MOVE_MARGIN_S
        deadline = time.monotonic() + budget
        try:
            next_watch = time.monotonic() + _MOVE_WATCH_S
            while True:
                time.sleep(_MOVE_POLL_S)  # outside the lock: the monitor kicks meanwhile
                if time.monotonic() >= next_watch:
                    next_watch += _MOVE_WATCH_S
                    self._poll_move_watch()  # e.g. the held product; raising stops the move below
                with self._lock:
                    self._raise_if_faulted()
                    status = control.getAsyncOperationProgressEx()
                    if not status.isAsyncOperationRunning():
                        reached = np.max(np.abs(np.asarray(self._receive.getActualTCPPose())[:3] - target[:3])) < _POSE_REACHED_M
                        if status.operationId() != before or reached:
                            return
                if time.monotonic() > deadline:
                    raise DeviceTimeoutError(
                        f"{self.name}: moveL to {np.round(target[:3], 4).tolist()} did not finish within {budget:.1f} s: stopped",
                        self.name,
                    )
        except BaseException:
            self._halt_quietly()
            raise
        finally:
            self._moving = False

    # ----------------------------------------------------------------- health
    def _health(self) -> dict:
        with self._lock:
            receive, control = self._receive, self._control
            robot_mode, safety_mode = receive.getRobotMode(), receive.getSafetyMode()
            self._check_safety()
            faults = []
            if self._fault is not None:
                faults.append(self._fault[1])
            if robot_mode != ROBOT_MODE_RUNNING:
                faults.append(f"robot mode {_mode(ROBOT_MODES, robot_mode)}: power on and release the brakes on the pendant")
            running = control.isProgramRunning()
            if not running:
                faults.append("the RTDE control script is not running")
            return {
                "host": self.config.host,
                "robot_mode": _mode(ROBOT_MODES, robot_mode),
                "safety_mode": _mode(SAFETY_MODES, safety_mode),
                "program_running": running,
                "tcp_pose": [round(float(v), 4) for v in receive.getActualTCPPose()],
                "controller_time_s": round(float(receive.getTimestamp()), 3),
                "watchdog_hz": self.config.watchdog_hz,
                "faults": faults,
            }


def _quietly(action: Callable) -> None:
    try:
        action()
    except Exception as exc:  # noqa: BLE001  (shutdown paths: log and carry on)
        log.warning("%s failed during shutdown: %s", getattr(action, "__name__", action), exc)
