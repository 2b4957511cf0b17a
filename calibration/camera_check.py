"""The camera-to-robot check: move the arm by small known steps and watch the image move.

From the image shift per millimetre of arm motion along robot X and Y (phase correlation,
ignoring what moves with the camera) it reports the scale at the working distance, in mm per
pixel, and the camera's rotation about its viewing axis relative to the robot's X/Y axes.

Steps are measured by the arm's own reported pose, not the commanded one, since a move settles
to within a fraction of a millimetre, which is a few percent of a small step. The arm moves at
low speed, returns to its start after each step, and stops on any error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ihvs.calibration.resolution import half_play_mm, needed_mm_per_input_px
from ihvs.calibration.scenes import CALIBRATION_SPEED_M_S, Scene, go_to, goal_pose, offset, read_at
from ihvs.calibration.shift import CLEAR_PEAK, scene_shift
from ihvs.config import ProductConfig, pose
from ihvs.crop import MODEL_INPUT, Crop
from ihvs.errors import CalibrationError, ConfigError

DEFAULT_STEP_MM = 4.0  # about 6 px on the sim's hand camera: well clear of the camera-fixed peak
MAX_STEP_MM = 5.0  # small steps: the view must still overlap, and nothing is near at servo height
ROTATION_WARN_DEG = 2.0  # the crop is an axis-aligned window: a slanted edge blurs across it
CONSISTENCY_SHARE = 0.1  # opposite steps must shift the image oppositely to within this share
# Two axes that both lie in the image plane shift it at right angles and by the same amount;
# one that does not (the in-hand camera looks along robot X) is not used for scale or rotation.
SQUARE_COSINE, SQUARE_RATIO = 0.2, 1.25
HOVER_MM = 5.0  # in-hand check: pads this far above a standing product, clear of it in every step


@dataclass
class AxisMotion:
    """The image shift per mm of arm motion along one robot axis, or why there is none."""

    axis: str
    px_per_mm: np.ndarray | None  # (x right, y down); None when the shift was not clear
    problem: str = ""

    @property
    def scale(self) -> float:
        return float(np.linalg.norm(self.px_per_mm)) if self.px_per_mm is not None else 0.0

    @property
    def angle_deg(self) -> float:
        """The angle of the image motion from the nearest image axis, -45..45."""
        u, v = self.px_per_mm
        return float((np.degrees(np.arctan2(v, u)) + 45.0) % 90.0 - 45.0)


@dataclass
class CameraCheck:
    role: str
    axes: dict[str, AxisMotion]
    step_mm: float

    @property
    def in_plane(self) -> list[str]:
        """The robot axes whose motion lies in the image plane: both for a camera looking
        straight down, one for a camera looking along the other."""
        clear = [a for a in "XY" if self.axes[a].px_per_mm is not None]
        if len(clear) == 2:
            x, y = self.axes["X"], self.axes["Y"]
            cosine = abs(float(x.px_per_mm @ y.px_per_mm)) / (x.scale * y.scale)
            ratio = max(x.scale, y.scale) / min(x.scale, y.scale)
            if cosine > SQUARE_COSINE or ratio > SQUARE_RATIO:
                return [max(clear, key=lambda a: self.axes[a].scale)]
        return clear

    @property
    def px_per_mm(self) -> float:
        return float(np.mean([self.axes[a].scale for a in self.in_plane]))

    @property
    def mm_per_px(self) -> float:
        return 1.0 / self.px_per_mm

    @property
    def rotation_deg(self) -> float:
        """The camera's roll about its viewing axis, right-handed about the direction it looks
        (as ``roll_deg`` of a simulated mount); the image motion turns the other way."""
        return -float(np.mean([self.axes[a].angle_deg for a in self.in_plane]))


def _direction(motion: AxisMotion) -> str:
    if motion.px_per_mm is None:
        return f"robot +{motion.axis}: no clear shift"
    u, v = motion.px_per_mm
    word = ("right" if u > 0 else "left") if abs(u) >= abs(v) else ("down" if v > 0 else "up")
    return f"robot +{motion.axis} moves the image {word}"


def check_view(product: ProductConfig, role: str) -> tuple[Scene, np.ndarray]:
    """The scene and TCP pose at which a camera sees what it works on.

    Hand: the stage-1 goal, a product held, the previous one below. In-hand: the pads just above
    a product standing at the supply; moving the arm then moves that product in the image as a
    suction offset would, so the scale is the one at the held product's face."""
    if role == "hand":
        return Scene(1, held=True), goal_pose(product, 1)
    return Scene(1, held=False, at_supply=True), pose(product.supply.xy_m, product.supply_pick_z_m + HOVER_MM / 1000.0)


def plan_steps(start: np.ndarray, step_mm: float, workspace) -> list[np.ndarray]:
    """The step targets around ``start``; refuses if one would leave the workspace."""
    if not 0.5 <= step_mm <= MAX_STEP_MM:
        raise ConfigError(f"step {step_mm} mm: use 0.5 to {MAX_STEP_MM:.0f} mm (small steps keep the view overlapping)")
    targets = [offset(start, dx, dy) for dx, dy in ((step_mm, 0), (-step_mm, 0), (0, step_mm), (0, -step_mm))]
    for target in targets:
        if not workspace.contains(target[:3]):
            raise ConfigError(
                f"a {step_mm:g} mm step from the TCP at {np.round(start[:3], 4).tolist()} leaves the arm's workspace: "
                "jog the arm further inside it before the check"
            )
    return targets


def measure(cell, role: str, step_mm: float = DEFAULT_STEP_MM, speed: float = CALIBRATION_SPEED_M_S) -> CameraCheck:
    """Step the arm around where it is now and measure the image shift of camera ``role``."""
    arm = cell.arm
    start = arm.tcp_pose()
    targets = plan_steps(start, step_mm, arm.limits.workspace)
    try:
        reference, at_start = read_at(cell, role, start, speed)
        samples = []
        for target in targets:
            image, reached = read_at(cell, role, target, speed)
            samples.append(((reached[:2] - at_start[:2]) * 1000.0, scene_shift(reference, image)))
            go_to(arm, start, speed)
    except BaseException:
        arm.stop()
        raise
    axes = {axis: _axis_motion(axis, i, samples[2 * i : 2 * i + 2]) for i, axis in enumerate("XY")}
    if all(m.px_per_mm is None for m in axes.values()):
        raise CalibrationError(
            f"the {role} camera's image did not clearly move when the arm stepped {step_mm:g} mm ("
            + "; ".join(m.problem for m in axes.values())
            + "): it must see a still, textured scene at its working distance (the box with a product in it), not only the tool"
        )
    return CameraCheck(role, axes, step_mm)


def _axis_motion(axis: str, i: int, pair) -> AxisMotion:
    """Image shift per mm along robot ``axis`` from its +step and -step, if both are clear and
    opposite (a zoom, or something moving in view, is neither)."""
    (move_plus, plus), (move_minus, minus) = pair
    weakest = min(plus.peak, minus.peak)
    if weakest < CLEAR_PEAK:
        return AxisMotion(axis, None, f"robot {axis}: correlation {weakest:.2f}, below {CLEAR_PEAK}")
    travel = move_plus[i] - move_minus[i]
    rate = (plus.vector - minus.vector) / travel
    mismatch = np.linalg.norm(plus.vector + minus.vector - rate * (move_plus[i] + move_minus[i]))
    if mismatch > CONSISTENCY_SHARE * np.linalg.norm(plus.vector - minus.vector):
        return AxisMotion(
            axis, None,
            f"robot {axis}: opposite steps shifted the image {np.round(plus.vector, 1).tolist()} and "
            f"{np.round(minus.vector, 1).tolist()} px, not opposite",
        )
    return AxisMotion(axis, rate)


def assess(check: CameraCheck, product: ProductConfig | None, crop: Crop | None) -> tuple[list[str], list[str]]:
    """(report lines, warnings) for a measured check."""
    lines = [f"{check.role} camera, steps of {check.step_mm:g} mm: image shift (x right, y down) per mm of arm motion:"]
    for motion in check.axes.values():
        if motion.px_per_mm is None:
            lines.append(f"  robot {motion.axis}: no clear shift ({motion.problem})")
        else:
            u, v = motion.px_per_mm
            used = "" if motion.axis in check.in_plane else " (not used: it runs partly along the view)"
            lines.append(f"  robot {motion.axis}: ({u:+.3f}, {v:+.3f}) px = {motion.scale:.3f} px/mm{used}")
    lines += [
        "  " + "; ".join(_direction(m) for m in check.axes.values()),
        f"  scale at the working distance: {check.px_per_mm:.3f} px/mm = {check.mm_per_px:.3f} mm/px "
        f"(from robot {' and '.join(check.in_plane)})",
        f"  rotation about the viewing axis: {check.rotation_deg:+.2f} deg relative to the robot's X/Y axes",
    ]
    warnings = []
    if abs(check.rotation_deg) > ROTATION_WARN_DEG:
        warnings.append(
            f"warning: the {check.role} camera is mounted rotated by {check.rotation_deg:+.1f} deg about its viewing axis "
            f"(more than {ROTATION_WARN_DEG:.0f}): turn it by {-check.rotation_deg:+.1f} deg so the robot's axes run along "
            "the image's rows and columns (a crop is an axis-aligned window: slanted edges cross it)"
        )
    need = needed_mm_per_input_px(product)
    play = half_play_mm(product)
    who = product.name if product is not None else "the tight Cable package"
    lines.append(
        f"  needed for {who} (+-{play:g} mm of play): at most {need:.2f} mm per model-input pixel, so at most "
        f"{need:.2f} mm/px in the full image even with the smallest ({MODEL_INPUT} px) crop"
    )
    if check.mm_per_px > need:
        warnings.append(
            f"warning: the {check.role} camera resolves {check.mm_per_px:.2f} mm/px, coarser than the {need:.2f} mm/px "
            f"even a {MODEL_INPUT} px crop needs for {who}: mount it closer to what it looks at, or use a larger colour mode"
        )
    if crop is not None:
        side = max(crop.w, crop.h)
        per_input = check.mm_per_px * side / MODEL_INPUT
        lines.append(f"  with crop {crop.as_list()}: {per_input:.2f} mm per model-input pixel along its larger side ({side} px)")
        # The hand crop locates an edge; the in-hand one reads the whole face, which averages
        # over many pixels, so only the hand crop is held to this.
        if check.role == "hand" and per_input > need:
            warnings.append(
                f"warning: crop {crop.as_list()} makes a model-input pixel {per_input:.2f} mm, coarser than the {need:.2f} mm "
                f"{who} needs: shrink its larger side to at most {int(MODEL_INPUT * need / check.mm_per_px)} px "
                "('ihvs calibrate crop --camera hand --auto' keeps within it)"
            )
    return lines, warnings
