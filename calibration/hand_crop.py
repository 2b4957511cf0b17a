"""Proposing the hand camera's crop from views of two stages.

The hand crop must make every stage look like the one the model was trained on (DESIGN
section 1). So it may show only what is the same at every stage, from every pose the arm
starts a servo run from: the previously placed product's free edge and the free place next to
it. It must leave out

- what lies beyond the previous product: the box wall at stage 1, an older neighbour later;
  found as what differs between the views of stage 1 and stage 2 taken at the same pose
  relative to each goal;
- what moves with the camera: the tool and the held product (which hangs differently each
  pick); found as what stays put in the image while the arm moves and the scene shifts.

Both are sampled at the goal and at the corners of the start region, so the crop keeps its
properties wherever a run starts. Of the windows that avoid both, the proposal is the largest
one with scene detail in it, no coarser than the task's resolution needs, and as close as
possible to the held product (the free place lies right below it).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ihvs.calibration.shift import CLEAR_PEAK, fit_jacobian, grey, scene_shift
from ihvs.crop import MODEL_INPUT, Crop
from ihvs.errors import CalibrationError

STILL_GREY = 6.0  # grey levels: a pixel this close in two frames did not change
CHANGED_GREY = 20.0  # and this far apart, it did
STAGE_DIFF_GREY = 12.0  # stage views further apart than this differ there
MARGIN_PX = 4  # kept between the window and anything it must leave out
CELL_PX = 4  # the window search runs on cells of this size
MAX_WINDOW_ASPECT = 1.5  # near-square: both robot axes resolved alike in the 64 x 64 input
NEAR_BEST = 0.95  # windows this close to the largest count as large as it
MIN_DETAIL = 0.25  # share of a window's cells that must show scene detail


@dataclass
class PoseViews:
    """Frames of one scene (stage and suction offset): at the goal and at start poses around it."""

    goal: np.ndarray
    moves_mm: list[tuple[float, float]]  # each start pose relative to the goal, robot X/Y
    starts: list[np.ndarray]


@dataclass
class HandAnalysis:
    crop: Crop
    stage_diff: np.ndarray  # bool masks, full image size
    camera_fixed: np.ndarray
    scene_detail: np.ndarray
    px_per_mm: float  # scene shift per mm of arm motion, at the depth that dominates the view
    jacobian: np.ndarray  # image px per robot mm


def _smooth(image: np.ndarray) -> np.ndarray:
    return cv2.GaussianBlur(grey(image), (0, 0), 1.0)


def _translate(image: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """``image`` moved back by ``shift`` px, so that scene points line up with the reference."""
    matrix = np.float32([[1, 0, -shift[0]], [0, 1, -shift[1]]])
    return cv2.warpAffine(image, matrix, image.shape[1::-1], flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def motion_masks(views: PoseViews) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """(camera-fixed, scene detail, scene shift per start) for one scene.

    Camera-fixed: unchanged at every start pose although the scene there moved. Scene detail:
    changed in place but matches the shifted scene. Uniform areas are neither."""
    goal = _smooth(views.goal)
    still = np.ones(goal.shape, bool)
    moved_away = np.zeros(goal.shape, bool)
    detail = np.zeros(goal.shape, bool)
    shifts = []
    for move, frame in zip(views.moves_mm, views.starts, strict=True):
        found = scene_shift(views.goal, frame)
        if found.peak < CLEAR_PEAK:
            raise CalibrationError(
                f"the hand camera's view did not clearly shift when the arm moved {move} mm from the goal "
                f"(correlation {found.peak:.2f}): it must see the box and the previous product, still and lit"
            )
        shift = found.vector
        shifts.append(shift)
        other = _smooth(frame)
        in_place = np.abs(goal - other)
        aligned = np.abs(goal - _translate(other, shift))
        still &= in_place < STILL_GREY
        moved_away |= aligned > CHANGED_GREY
        detail |= (in_place > CHANGED_GREY) & (aligned < STILL_GREY)
    return still & moved_away, detail, shifts


def stage_difference(first: PoseViews, second: PoseViews) -> np.ndarray:
    """Where the views of two stages differ, at the goal or any start pose."""
    differ = np.abs(_smooth(first.goal) - _smooth(second.goal)) > STAGE_DIFF_GREY
    for a, b in zip(first.starts, second.starts, strict=True):
        differ |= np.abs(_smooth(a) - _smooth(b)) > STAGE_DIFF_GREY
    return differ


def _dilate(mask: np.ndarray, px: int) -> np.ndarray:
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
    return cv2.dilate(mask.astype(np.uint8), kernel) > 0


def _cells(mask: np.ndarray, reduce) -> np.ndarray:
    h, w = mask.shape[0] // CELL_PX, mask.shape[1] // CELL_PX
    return reduce(mask[: h * CELL_PX, : w * CELL_PX].reshape(h, CELL_PX, w, CELL_PX), axis=(1, 3))


def best_window(allowed: np.ndarray, detail: np.ndarray, anchor_xy, max_side_px: int) -> Crop | None:
    """The largest window of allowed pixels, sides 64..``max_side_px`` px and aspect at most
    ``MAX_WINDOW_ASPECT``, that shows scene detail; of the (nearly) largest, the one nearest
    ``anchor_xy``."""
    free = _cells(allowed, np.all)
    info = _cells(detail, np.any).astype(float)
    rows, cols = free.shape
    blocked_below = np.vstack([np.zeros((1, cols), int), np.cumsum(~free, axis=0)])
    info_sum = np.zeros((rows + 1, cols + 1))
    info_sum[1:, 1:] = info.cumsum(0).cumsum(1)
    least = -(-MODEL_INPUT // CELL_PX)
    most = max(least, max_side_px // CELL_PX)
    ax, ay = anchor_xy[0] / CELL_PX, anchor_xy[1] / CELL_PX
    candidates = []
    for y0 in range(rows):
        for y1 in range(y0 + least, min(rows, y0 + most) + 1):
            h = y1 - y0
            open_cols = (blocked_below[y1] - blocked_below[y0]) == 0
            widest = min(most, int(h * MAX_WINDOW_ASPECT + 1e-9))
            narrowest = max(least, int(np.ceil(h / MAX_WINDOW_ASPECT - 1e-9)))
            for c0, c1 in _runs(open_cols):
                w = min(widest, int(c1 - c0))
                if w < narrowest:
                    continue
                x0 = int(np.clip(round(ax - w / 2), c0, c1 - w))
                shown = info_sum[y1, x0 + w] - info_sum[y0, x0 + w] - info_sum[y1, x0] + info_sum[y0, x0]
                if shown < MIN_DETAIL * w * h:
                    continue  # e.g. the inside of the tool: uniform, nothing to servo on
                distance = float(np.hypot(x0 + w / 2 - ax, (y0 + y1) / 2 - ay))
                candidates.append((w * h, distance, Crop(x0 * CELL_PX, y0 * CELL_PX, w * CELL_PX, h * CELL_PX)))
    if not candidates:
        return None
    largest = max(c[0] for c in candidates)
    return min((c for c in candidates if c[0] >= NEAR_BEST * largest), key=lambda c: c[1])[2]


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each run of True."""
    padded = np.concatenate([[False], flags, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(int)))
    return list(zip(edges[::2], edges[1::2]))


def propose_hand_crop(stage_views: dict[int, list[PoseViews]], max_mm_per_input_px: float) -> HandAnalysis:
    """The hand crop from views of two stages (each a list over suction offsets, the same
    offsets and start poses in the same order for both stages)."""
    if len(stage_views) != 2:
        raise ValueError(f"needs the views of two stages, got {sorted(stage_views)}")
    first, second = (stage_views[k] for k in sorted(stage_views))
    shape = first[0].goal.shape[:2]
    stage_diff = np.zeros(shape, bool)
    fixed = np.zeros(shape, bool)
    detail = np.zeros(shape, bool)
    moves, shifts = [], []
    for a, b in zip(first, second, strict=True):
        stage_diff |= stage_difference(a, b)
        for views in (a, b):
            f, d, s = motion_masks(views)
            fixed |= f
            detail |= d
            moves += views.moves_mm
            shifts += s
    if not fixed.any():
        raise CalibrationError(
            "the hand camera sees nothing that moves with it (tool or held product): check that a product "
            "was held in every view, and that the camera is the one on the tool"
        )
    jacobian = fit_jacobian(np.array(moves), np.array(shifts))
    px_per_mm = float(np.sqrt(abs(np.linalg.det(jacobian))))
    max_side = int(MODEL_INPUT * max_mm_per_input_px * px_per_mm)
    allowed = ~_dilate(stage_diff, MARGIN_PX) & ~_dilate(fixed, MARGIN_PX)
    ys, xs = np.nonzero(fixed)
    crop = best_window(allowed, _dilate(detail, 2 * MARGIN_PX) & allowed, (xs.mean(), ys.mean()), max_side)
    if crop is None:
        share = 100.0 * allowed.mean()
        raise CalibrationError(
            f"no window of at least {MODEL_INPUT}x{MODEL_INPUT} px shows the same at stage 1 and 2 while "
            f"leaving out the tool and held product ({share:.0f} % of the image is usable): the hand camera "
            "must see the previous product's free edge and the free place next to it; aim it there, or "
            "give a region with --roi"
        )
    return HandAnalysis(crop, stage_diff, fixed, detail, px_per_mm, jacobian)
