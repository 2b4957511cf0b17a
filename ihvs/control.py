"""The closed loop: latent proportional control at a fixed rate (DESIGN.md sections 2 and 4).

    goal = read_goal(cell, product, estimator, control)          # from the in-hand image I_z
    result = servo(cell, product, estimator, goal.mean_m, control)
    # result.converged, result.ticks, result.log (one TickRecord per tick)

Each tick, on the cell's clock and a drift-free schedule: check that the product is still held,
read a hand frame newer than the last, crop it with the product's calibrated crop for that
camera and colour mode, estimate the position ``x_t``, and send ``u = K (x_g - x_t)`` (X and Y
only, clipped per axis to ``control.max_speed_m_s``) through ``Arm.speed_l``, which clips again;
the log keeps what the arm actually sent. The loop ends when the estimated error has stayed
below the tolerance for ``converge_ticks`` ticks, or after ``max_ticks``. A run of
``max_missed_deadlines`` late ticks raises ``ControlError``. The arm is stopped on every exit:
convergence, the tick limit, any exception (a stale or missing frame, a lost product, a device
fault) and Ctrl-C. The loop never releases the product and never reads simulator ground truth.

``move_by_estimate`` is the one-look, one-move alternative the CFIL baseline uses, with the same
checks (fresh frames, the product held, the arm stopped on every exit).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from ihvs.cell import Cell
from ihvs.clock import Spinner
from ihvs.config import ControlConfig, ProductConfig
from ihvs.crop import Crop
from ihvs.drivers.base import Camera, Frame, StaleFrameError
from ihvs.errors import ControlError

SETTLE_S = 0.2  # after a straight move, before a frame counts (vibration, exposure)


@dataclass(frozen=True)
class Goal:
    """Where to servo to, in the estimator's frame, and what to do after the servo.

    ``correction_m`` is a straight X/Y move made after the servo: zero for ihVS-NVAE, whose goal
    already includes how the product hangs; the in-hand correction for the CFIL baseline."""

    mean_m: np.ndarray
    std_m: np.ndarray
    correction_m: np.ndarray = field(default_factory=lambda: np.zeros(2))


class Estimator(Protocol):
    """What the loop needs from a model: positions in metres, in the robot's X and Y axes."""

    method: str

    def hand_position(self, image64: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``x_t`` (mean, std) from the 64 x 64 hand crop."""

    def goal(self, inhand64: np.ndarray) -> Goal:
        """The servo goal from the 64 x 64 in-hand crop."""


@dataclass
class TickRecord:
    """One tick as it happened. Positions in metres; ``sent`` is the twist the arm sent."""

    tick: int
    clock_s: float  # loop clock when the tick started
    slip_s: float  # how late the tick started against its deadline (loop clock)
    missed: bool  # the previous tick overran this tick's deadline
    frame_number: int
    x_m: list[float]
    x_std_m: list[float]
    goal_m: list[float]
    error_m: list[float]  # goal - x, the estimated displacement still to go
    # "speed": a velocity command sent; "stop": converged, the arm stopped; "move" and "look": a
    # one-shot move by the estimate (``move_by_estimate``) and the look after it.
    action: str
    sent: list[float]  # the twist sent after both clippings; for "move" the displacement [m]; else zeros
    clipped_by: list[str]
    latency_s: float  # frame received to command sent, wall clock (perf_counter)


@dataclass
class ServoResult:
    converged: bool
    ticks: int
    reason: str  # "converged", "max_ticks", or "one_shot" (move_by_estimate)
    error_m: np.ndarray  # the last estimated goal - x
    duration_s: float  # loop clock, first tick to the end
    log: list[TickRecord]

    @property
    def latencies_s(self) -> np.ndarray:
        return np.array([r.latency_s for r in self.log if r.action in ("speed", "move")])

    @property
    def slips_s(self) -> np.ndarray:
        return np.array([r.slip_s for r in self.log])


def camera_crop(product: ProductConfig, role: str, camera: Camera) -> Crop:
    """The product's calibrated crop for this camera's serial and colour mode."""
    mode = camera.color_mode
    return product.crop_for(role, camera.serial, mode.width, mode.height)


def _model_input(crop: Crop, frame: Frame, camera: Camera) -> np.ndarray:
    if frame.serial != camera.serial:
        raise ControlError(f"{camera.name} delivered a frame from camera {frame.serial}, not {camera.serial}: check the wiring and the cell config")
    try:
        return crop.apply(frame.image)
    except ValueError as exc:
        raise ControlError(f"{camera.name}: {exc}; the colour mode differs from the one the crop was calibrated for") from None


def _finite(values, what: str, method: str) -> np.ndarray:
    array = np.asarray(values, dtype=float).reshape(-1)
    if array.shape != (2,) or not np.all(np.isfinite(array)):
        raise ControlError(f"the {method} model returned {what} {values!r}; expected 2 finite numbers: the arm is stopped")
    return array


def read_goal(cell: Cell, product: ProductConfig, estimator: Estimator, control: ControlConfig) -> Goal:
    """Read ``I_z`` from the in-hand camera and estimate the goal (Algorithm 1, lines 3-5)."""
    camera = cell.cameras["inhand"]
    frame = camera.read(control.frame_timeout_s)
    goal = estimator.goal(_model_input(camera_crop(product, "inhand", camera), frame, camera))
    return Goal(
        _finite(goal.mean_m, "a goal", estimator.method),
        np.asarray(goal.std_m, dtype=float),
        _finite(goal.correction_m, "a correction", estimator.method),
    )


def clip_xy(velocity_xy: np.ndarray, max_speed_m_s: float) -> np.ndarray:
    """Per-axis clipping to the servo speed limit (the paper's action range)."""
    return np.clip(velocity_xy, -max_speed_m_s, max_speed_m_s)


def _observe(camera: Camera, crop: Crop, estimator: Estimator, control: ControlConfig, last_stamp: float | None):
    """Read a hand frame newer than ``last_stamp`` and estimate ``x_t``; returns the frame, when it
    was received (perf_counter), and the estimate."""
    frame = camera.read(control.frame_timeout_s)
    received = time.perf_counter()
    if last_stamp is not None and frame.timestamp_s <= last_stamp:
        raise StaleFrameError(
            f"{camera.name} frame {frame.frame_number} is stamped {frame.timestamp_s:.3f} s, not after the "
            f"previous one ({last_stamp:.3f} s): the stream is frozen or replaying; the arm is stopped",
            camera.name,
        )
    x, x_std = estimator.hand_position(_model_input(crop, frame, camera))
    return frame, received, _finite(x, "a position", estimator.method), np.asarray(x_std, dtype=float).reshape(-1)


def servo(cell: Cell, product: ProductConfig, estimator: Estimator, goal_m, control: ControlConfig) -> ServoResult:
    """Servo the TCP in X/Y until the estimate says it is at ``goal_m``; see the module docstring."""
    arm, gripper, camera, clock = cell.arm, cell.gripper, cell.cameras["hand"], cell.clock
    goal = _finite(goal_m, "a goal", estimator.method)
    crop = camera_crop(product, "hand", camera)
    gain, tolerance_m = control.gain_per_s, control.tolerance_mm / 1000.0
    log: list[TickRecord] = []
    within, missed_run = 0, 0
    last_stamp = None
    error = np.full(2, np.nan)
    started = clock.now()
    spinner = Spinner(clock, 1.0 / control.rate_hz)
    try:
        for tick in range(control.max_ticks):
            slip = spinner.wait() if tick else 0.0
            missed = spinner.missed if tick else False
            missed_run = missed_run + 1 if missed else 0
            if missed_run >= control.max_missed_deadlines:
                raise ControlError(
                    f"{missed_run} control ticks in a row missed their {1000.0 / control.rate_hz:.0f} ms deadline "
                    f"(last one {slip * 1000:.0f} ms late): the arm is stopped; the computer is too slow or overloaded"
                )
            tick_clock = clock.now()
            gripper.require_object()
            frame, received, x, x_std = _observe(camera, crop, estimator, control, last_stamp)
            last_stamp = frame.timestamp_s
            error = goal - x
            within = within + 1 if float(np.linalg.norm(error)) < tolerance_m else 0
            record = dict(
                tick=tick, clock_s=tick_clock, slip_s=slip, missed=missed, frame_number=int(frame.frame_number),
                x_m=x.tolist(), x_std_m=x_std.tolist(), goal_m=goal.tolist(),
                error_m=error.tolist(),
            )
            if within >= control.converge_ticks:
                arm.stop()
                log.append(TickRecord(**record, action="stop", sent=[0.0] * 6, clipped_by=[], latency_s=time.perf_counter() - received))
                return ServoResult(True, tick + 1, "converged", error, clock.now() - started, log)
            velocity = np.zeros(6)
            velocity[:2] = clip_xy(gain * error, control.max_speed_m_s)
            command = arm.speed_l(velocity)
            latency = time.perf_counter() - received
            log.append(TickRecord(
                **record, action="speed", sent=np.asarray(command.velocity, dtype=float).tolist(),
                clipped_by=list(command.clipped_by), latency_s=latency,
            ))
        return ServoResult(False, control.max_ticks, "max_ticks", error, clock.now() - started, log)
    finally:
        arm.stop()


def move_by_estimate(cell: Cell, product: ProductConfig, estimator: Estimator, goal_m, control: ControlConfig) -> ServoResult:
    """One look, one move: estimate ``x`` from one hand frame and make a straight move by
    ``goal - x`` (the CFIL baseline's coarse step). A second frame after the move gives the
    residual estimate, which is logged and returned but not acted on."""
    arm, gripper, camera, clock = cell.arm, cell.gripper, cell.cameras["hand"], cell.clock
    goal = _finite(goal_m, "a goal", estimator.method)
    crop = camera_crop(product, "hand", camera)
    started = clock.now()
    log: list[TickRecord] = []
    try:
        gripper.require_object()
        frame, received, x, x_std = _observe(camera, crop, estimator, control, None)
        error = goal - x
        tcp = arm.tcp_pose()
        target = tcp.copy()
        target[:2] += error
        latency = time.perf_counter() - received  # the command goes out here; the move then blocks
        arm.move_l(target)
        clock.sleep_until(clock.now() + SETTLE_S)
        log.append(TickRecord(
            tick=0, clock_s=started, slip_s=0.0, missed=False, frame_number=int(frame.frame_number), x_m=x.tolist(),
            x_std_m=x_std.tolist(), goal_m=goal.tolist(), error_m=error.tolist(), action="move",
            sent=[float(error[0]), float(error[1]), 0.0, 0.0, 0.0, 0.0], clipped_by=[], latency_s=latency,
        ))
        gripper.require_object()
        frame, received, x, x_std = _observe(camera, crop, estimator, control, frame.timestamp_s)
        residual = goal - x
        log.append(TickRecord(
            tick=1, clock_s=clock.now(), slip_s=0.0, missed=False, frame_number=int(frame.frame_number), x_m=x.tolist(),
            x_std_m=x_std.tolist(), goal_m=goal.tolist(), error_m=residual.tolist(), action="look",
            sent=[0.0] * 6, clipped_by=[], latency_s=time.perf_counter() - received,
        ))
        return ServoResult(True, 1, "one_shot", residual, clock.now() - started, log)
    finally:
        arm.stop()


def write_tick_log(path: Path, records: list[TickRecord], context: dict | None = None) -> Path:
    """Append one JSON line per tick (with ``context``: stage, trial, method) to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        for record in records:
            f.write(json.dumps({**(context or {}), **asdict(record)}) + "\n")
    return path
