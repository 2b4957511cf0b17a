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

Between ticks the gripper is checked ``control.watch_hz`` times a second, so a product lost
mid-servo stops the arm within a fraction of a period. A frame must be newer than the last one
and must not arrive late (``control.max_frame_delay_s`` beyond the camera's usual latency); after
one such frame the arm is stopped and the frame read again (``control.retry.frame_rereads``), and
the loop goes on only if the new one is good. Estimates must be finite and plausible: a
displacement longer than ``control.max_displacement_mm``, or outside the estimator's trust region
(what its training data covered), stops the arm instead of driving it there.

``move_by_estimate`` is the one-look, one-move alternative the CFIL baseline uses, with the same
checks (fresh frames, the product held, plausible estimates, the arm stopped on every exit).
"""

from __future__ import annotations

import json
import time
import weakref
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from ihvs.cell import Cell
from ihvs.clock import Spinner
from ihvs.config import ControlConfig, ProductConfig
from ihvs.crop import Crop
from ihvs.drivers.base import Camera, Frame, LateFrameError, StaleFrameError
from ihvs.errors import ControlError

SETTLE_S = 0.2  # after a straight move, before a frame counts (vibration, exposure)
# How fast the "usual latency" of a camera may creep up: 100 ppm, far above a crystal's drift
# between the camera's clock and ours, far below any real congestion.
LATENCY_DRIFT = 1e-4
REREAD_PAUSE_S = 0.1  # after a bad frame, between the stop and the next read: the arm comes to rest


@dataclass(frozen=True)
class Goal:
    """Where to servo to, in the estimator's frame, and what to do after the servo.

    ``correction_m`` is a straight X/Y move made after the servo: zero for ihVS-NVAE, whose goal
    already includes how the product hangs; the in-hand correction for the CFIL baseline."""

    mean_m: np.ndarray
    std_m: np.ndarray
    correction_m: np.ndarray = field(default_factory=lambda: np.zeros(2))


@dataclass(frozen=True)
class TrustRegion:
    """Where an estimator's outputs can be believed: per axis, the largest |x| and |x_g| its
    training data covered, with a margin. Beyond it the model extrapolates."""

    position_m: np.ndarray
    goal_m: np.ndarray

    def problems(self, x=None, goal=None) -> list[str]:
        found = []
        for name, value, bound in (("position", x, self.position_m), ("goal", goal, self.goal_m)):
            if value is not None and np.any(np.abs(value) > bound):
                found.append(
                    f"the {name} {np.round(np.asarray(value) * 1000, 1).tolist()} mm lies outside the region the model "
                    f"was trained on (+-{np.round(bound * 1000, 1).tolist()} mm)"
                )
        return found


class Estimator(Protocol):
    """What the loop needs from a model: positions in metres, in the robot's X and Y axes. An
    estimator may also carry ``trust_region`` (a ``TrustRegion``) and ``guard`` (``ihvs.guard``)."""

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


def _std(values, what: str, method: str) -> np.ndarray:
    array = np.asarray(values, dtype=float).reshape(-1)
    if not np.all(np.isfinite(array)) or np.any(array < 0):
        raise ControlError(f"the {method} model returned the std of {what} {values!r}; expected finite numbers >= 0: the arm is stopped")
    return array


def check_plausible(estimator: Estimator, control: ControlConfig, x=None, goal=None) -> None:
    """``ControlError`` unless the estimates lie where a model can be believed: the displacement
    within ``control.max_displacement_mm``, both inside the estimator's trust region."""
    problems = []
    if x is not None and goal is not None:
        distance_mm = float(np.linalg.norm(np.asarray(goal) - np.asarray(x)) * 1000.0)
        if distance_mm > control.max_displacement_mm:
            problems.append(f"the goal is {distance_mm:.0f} mm away, more than the {control.max_displacement_mm:g} mm any model is trusted with")
    region = getattr(estimator, "trust_region", None)
    if region is not None:
        problems += region.problems(x, goal)
    if problems:
        raise ControlError(f"the {estimator.method} model's estimate is implausible: " + "; ".join(problems) + ": the arm is stopped, nothing moved on it")


class _Latency:
    """How much later than usual frames of one camera reach us: the offset between our clock
    and the frame's stamp, minus the smallest offset seen so far (which absorbs the offset
    between the camera's clock and ours; it creeps up by LATENCY_DRIFT to follow clock drift)."""

    def __init__(self):
        self.baseline: float | None = None
        self.seen_at = 0.0
        self.last_number: int | None = None

    def excess(self, received: float, frame: Frame) -> float:
        offset = received - frame.timestamp_s
        renumbered = self.last_number is not None and frame.frame_number < self.last_number  # a reopened camera
        if self.baseline is None or renumbered:
            self.baseline = offset
        else:
            self.baseline = min(self.baseline + LATENCY_DRIFT * max(received - self.seen_at, 0.0), offset)
        self.seen_at, self.last_number = received, frame.frame_number
        return offset - self.baseline


_LATENCIES: "weakref.WeakKeyDictionary[Camera, _Latency]" = weakref.WeakKeyDictionary()


def read_frame(cell: Cell, camera: Camera, control: ControlConfig, last_stamp: float | None = None, timeout_s: float | None = None) -> Frame:
    """A frame newer than ``last_stamp`` that did not arrive late, waiting up to ``timeout_s``
    (default ``control.frame_timeout_s``). After a stale or late one the arm is stopped and the
    frame read again, up to ``control.retry.frame_rereads`` times; then the ``StaleFrameError``
    (or ``LateFrameError``) propagates."""
    latency = _LATENCIES.setdefault(camera, _Latency())
    for attempt in range(control.retry.frame_rereads + 1):
        try:
            frame = camera.read(control.frame_timeout_s if timeout_s is None else timeout_s)
            if last_stamp is not None and frame.timestamp_s <= last_stamp:
                raise StaleFrameError(
                    f"{camera.name} frame {frame.frame_number} is stamped {frame.timestamp_s:.3f} s, not after the "
                    f"previous one ({last_stamp:.3f} s): the stream is frozen or replaying; the arm is stopped",
                    camera.name,
                )
            late = latency.excess(cell.clock.now(), frame)
            if late > control.max_frame_delay_s:
                raise LateFrameError(
                    f"{camera.name} frame {frame.frame_number} arrived {late * 1000:.0f} ms later than the camera's usual "
                    f"latency (limit {control.max_frame_delay_s * 1000:.0f} ms): it shows where the arm was, not where it "
                    "is; the arm is stopped. Check the USB link (bandwidth, hub, cable)",
                    camera.name,
                )
            return frame
        except StaleFrameError as exc:
            if attempt == control.retry.frame_rereads:
                raise
            cell.arm.stop()  # nothing acts on old news while we look again
            cell.note(exc, f"the arm was stopped and {camera.name} read again (retry {attempt + 1} of {control.retry.frame_rereads})")
            # The arm comes to rest (and stops ringing) before the next frame is taken.
            cell.clock.sleep_until(cell.clock.now() + max(REREAD_PAUSE_S, 1.0 / camera.color_mode.fps))
    raise AssertionError("unreachable")  # the loop returns or raises


def model_input(cell: Cell, product: ProductConfig, role: str, control: ControlConfig) -> np.ndarray:
    """A fresh, on-time frame of camera ``role``, cropped to the 64 x 64 model input."""
    camera = cell.cameras[role]
    return _model_input(camera_crop(product, role, camera), read_frame(cell, camera, control), camera)


def read_goal(
    cell: Cell, product: ProductConfig, estimator: Estimator, control: ControlConfig,
    inspect: Callable[[np.ndarray], None] | None = None,
) -> Goal:
    """Read ``I_z`` from the in-hand camera and estimate the goal (Algorithm 1, lines 3-5).
    ``inspect`` sees the 64 x 64 in-hand input first and may refuse it by raising (the guard)."""
    image = model_input(cell, product, "inhand", control)
    if inspect is not None:
        inspect(image)
    goal = estimator.goal(image)
    mean = _finite(goal.mean_m, "a goal", estimator.method)
    check_plausible(estimator, control, goal=mean)
    return Goal(mean, _std(goal.std_m, "the goal", estimator.method), _finite(goal.correction_m, "a correction", estimator.method))


def clip_xy(velocity_xy: np.ndarray, max_speed_m_s: float) -> np.ndarray:
    """Per-axis clipping to the servo speed limit (the paper's action range)."""
    return np.clip(velocity_xy, -max_speed_m_s, max_speed_m_s)


def _observe(cell: Cell, crop: Crop, estimator: Estimator, control: ControlConfig, last_stamp: float | None, moving: bool = False):
    """Read a good hand frame newer than ``last_stamp`` (``read_frame``) and estimate ``x_t``;
    returns the frame, when it was received (perf_counter), and the estimate. While the arm
    moves (``moving``) a read waits at most half a period: the last command holds meanwhile,
    and a camera that stopped answering must not let it run on for more than a period."""
    camera = cell.cameras["hand"]
    timeout = min(control.frame_timeout_s, 0.5 / control.rate_hz) if moving else None
    frame = read_frame(cell, camera, control, last_stamp, timeout)
    received = time.perf_counter()
    x, x_std = estimator.hand_position(_model_input(crop, frame, camera))
    return frame, received, _finite(x, "a position", estimator.method), _std(x_std, "the position", estimator.method)


def _wait_watching(spinner: Spinner, clock, check: Callable[[], None], every_s: float) -> float:
    """``spinner.wait()``, running ``check`` every ``every_s`` until the deadline is near."""
    while spinner.deadline - clock.now() > every_s:
        clock.sleep_until(clock.now() + every_s)
        check()
    return spinner.wait()


def servo(cell: Cell, product: ProductConfig, estimator: Estimator, goal_m, control: ControlConfig) -> ServoResult:
    """Servo the TCP in X/Y until the estimate says it is at ``goal_m``; see the module docstring."""
    arm, gripper, camera, clock = cell.arm, cell.gripper, cell.cameras["hand"], cell.clock
    goal = _finite(goal_m, "a goal", estimator.method)
    check_plausible(estimator, control, goal=goal)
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
            slip = _wait_watching(spinner, clock, gripper.require_object, 1.0 / control.watch_hz) if tick else 0.0
            missed = spinner.missed if tick else False
            missed_run = missed_run + 1 if missed else 0
            if missed_run >= control.max_missed_deadlines:
                raise ControlError(
                    f"{missed_run} control ticks in a row missed their {1000.0 / control.rate_hz:.0f} ms deadline "
                    f"(last one {slip * 1000:.0f} ms late): the arm is stopped; the computer is too slow or overloaded"
                )
            tick_clock = clock.now()
            gripper.require_object()
            frame, received, x, x_std = _observe(cell, crop, estimator, control, last_stamp, moving=tick > 0)
            last_stamp = frame.timestamp_s
            check_plausible(estimator, control, x, goal)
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
        frame, received, x, x_std = _observe(cell, crop, estimator, control, None)
        check_plausible(estimator, control, x, goal)  # one move acts on one estimate: never on a wild one
        error = goal - x
        tcp = arm.tcp_pose()
        target = tcp.copy()
        target[:2] += error
        latency = time.perf_counter() - received  # the command goes out here; the move then blocks
        arm.move_l(target, watch=gripper.require_object)
        clock.sleep_until(clock.now() + SETTLE_S)
        log.append(TickRecord(
            tick=0, clock_s=started, slip_s=0.0, missed=False, frame_number=int(frame.frame_number), x_m=x.tolist(),
            x_std_m=x_std.tolist(), goal_m=goal.tolist(), error_m=error.tolist(), action="move",
            sent=[float(error[0]), float(error[1]), 0.0, 0.0, 0.0, 0.0], clipped_by=[], latency_s=latency,
        ))
        gripper.require_object()
        frame, received, x, x_std = _observe(cell, crop, estimator, control, frame.timestamp_s)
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
