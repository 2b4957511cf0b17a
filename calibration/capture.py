"""The views each auto crop is computed from, taken through the cell's arm and cameras.

Hand camera: stage 1 and stage 2, each at the goal and at the four corners of the start
region, with the product held at both ends of its suction offset range. In-hand camera: the
arm at the stage-1 goal, the product held at the ends and the middle of that range, and once
with nothing in the hand.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ihvs.calibration.crop import overlay, preview_image, propose_inhand_crop
from ihvs.calibration.hand_crop import HandAnalysis, PoseViews, propose_hand_crop
from ihvs.calibration.resolution import half_play_mm, needed_mm_per_input_px
from ihvs.calibration.scenes import START_SPREAD_MM, Scene, Taught, go_to, goal_pose, offset, read_at
from ihvs.config import ProductConfig
from ihvs.crop import MODEL_INPUT, Crop

CROP_STAGES = (1, 2)  # wall beyond the previous product at stage 1, an older neighbour at 2
START_CORNERS = ((-1, -1), (-1, 1), (1, -1), (1, 1))


@dataclass
class AutoCrop:
    crop: Crop
    frame: np.ndarray  # a typical view, for the preview
    notes: list[str]
    hand: HandAnalysis | None = None
    product_mask: np.ndarray | None = None


def suction_offsets(product: ProductConfig) -> tuple[float, ...]:
    """Both ends of the suction offset range (where how the product hangs differs most)."""
    reach = product.suction_offset_range_mm
    return (-reach, reach) if reach > 0 else (0.0,)


def capture_hand_views(cell, product: ProductConfig, stager, taught: Taught | None = None,
                       spread_mm: float = START_SPREAD_MM) -> dict[int, list[PoseViews]]:
    """Per stage, per suction offset: the goal view and the views from the start corners."""
    moves = [(sx * spread_mm, sy * spread_mm) for sx, sy in START_CORNERS]
    views: dict[int, list[PoseViews]] = {}
    for stage in CROP_STAGES:
        views[stage] = []
        for suction in suction_offsets(product):
            stager.prepare(Scene(stage, held=True, offset_mm=suction))
            goal = goal_pose(product, stage, suction, taught)
            at_goal, _ = read_at(cell, "hand", goal)
            starts = [read_at(cell, "hand", offset(goal, dx, dy))[0] for dx, dy in moves]
            views[stage].append(PoseViews(at_goal, moves, starts))
            go_to(cell.arm, goal)  # back at the goal before the scene changes
    return views


def typical_view(cell, product: ProductConfig, role: str, stager, taught: Taught | None = None) -> np.ndarray:
    """The view at the stage-1 goal with a product held at its centre (what previews show)."""
    stager.prepare(Scene(1, held=True))
    return read_at(cell, role, goal_pose(product, 1, 0.0, taught))[0]


def auto_hand_crop(cell, product: ProductConfig, stager, taught: Taught | None = None) -> AutoCrop:
    views = capture_hand_views(cell, product, stager, taught)
    need = needed_mm_per_input_px(product)
    analysis = propose_hand_crop(views, need)
    crop, scale = analysis.crop, analysis.px_per_mm
    notes = [
        f"scene shift {scale:.2f} px per mm of arm motion; the crop's sides are capped at "
        f"{int(MODEL_INPUT * need * scale)} px so that a model-input pixel stays within {need:.2f} mm "
        f"(+-{half_play_mm(product):g} mm of play)",
        f"model input: {crop.w / MODEL_INPUT / scale:.2f} x {crop.h / MODEL_INPUT / scale:.2f} mm per pixel (x, y)",
    ]
    return AutoCrop(crop, typical_view(cell, product, "hand", stager, taught), notes, hand=analysis)


def capture_inhand_views(cell, product: ProductConfig, stager, taught: Taught | None = None) -> tuple[list[np.ndarray], np.ndarray]:
    """Frames at the stage-1 goal with the product held at -range, 0 and +range, and one without."""
    goal = goal_pose(product, 1, 0.0, taught)
    reach = product.suction_offset_range_mm
    held = []
    for suction in sorted({-reach, 0.0, reach}):
        stager.prepare(Scene(1, held=True, offset_mm=suction))
        held.append(read_at(cell, "inhand", goal)[0])
    stager.prepare(Scene(1, held=False))
    empty, _ = read_at(cell, "inhand", goal)
    return held, empty


def auto_inhand_crop(cell, product: ProductConfig, stager, taught: Taught | None = None) -> AutoCrop:
    held, empty = capture_inhand_views(cell, product, stager, taught)
    crop, mask = propose_inhand_crop(held, empty)
    ys, xs = np.nonzero(mask)
    notes = [f"held product seen in x {xs.min()}..{xs.max()}, y {ys.min()}..{ys.max()} px over suction offsets "
             f"+-{product.suction_offset_range_mm:.0f} mm"]
    return AutoCrop(crop, held[len(held) // 2], notes, product_mask=mask)


def mask_picture(result: AutoCrop) -> np.ndarray:
    """What an auto crop saw, over its typical view. Hand: red differs between stages, blue moves
    with the camera, green is usable scene detail. In-hand: blue is the held product."""
    if result.hand is not None:
        seen = result.hand
        usable = seen.scene_detail & ~seen.stage_diff & ~seen.camera_fixed
        layers = [(seen.stage_diff, (220, 40, 40)), (seen.camera_fixed, (40, 40, 220)), (usable, (40, 200, 40))]
        caption = "red: differs between stages  blue: moves with the camera  green: usable"
    else:
        layers = [(result.product_mask, (40, 40, 220))]
        caption = "blue: the held product over its suction offsets"
    return preview_image(overlay(result.frame, layers), result.crop, caption)
