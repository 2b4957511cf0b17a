"""Crop regions for calibration: checking a region, proposing the in-hand one, previewing a
region, and storing it in a product config.

The in-hand crop is the held product's extent: where frames with a product in the hand differ
from a frame without one, over the suction offsets a pick can have, plus a margin.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from pydantic import ValidationError
from ruamel.yaml.comments import CommentedMap, CommentedSeq

from ihvs.config import ProductConfig
from ihvs.crop import MAX_ASPECT, MODEL_INPUT, Crop
from ihvs.errors import CalibrationError, ConfigError
from ihvs.yamlio import format_errors, read_yaml, write_yaml

PRODUCT_DIFF_LEVEL = 25  # per channel, 0-255: a product there, not sensor noise or a shadow's edge
MIN_PRODUCT_SHARE = 0.005  # of the image: smaller difference blobs are specks, not the product
MARGIN_SHARE = 0.04  # of the product's extent, added on every side (how it hangs varies a little)
MIN_MARGIN_PX = 4
PREVIEW_COLOUR = (40, 220, 40)


def parse_roi(text: str) -> Crop:
    """``X,Y,W,H`` in pixels of the full image."""
    parts = [p.strip() for p in text.split(",")]
    try:
        values = [int(p) for p in parts]
    except ValueError:
        values = []
    if len(values) != 4:
        raise ConfigError(f"--roi {text!r}: give four whole pixel numbers X,Y,W,H (left, top, width, height), e.g. 150,60,120,96")
    return Crop.from_list(values)


def check_region(crop: Crop, width: int, height: int, source: str = "region") -> Crop:
    """``crop`` if it can be used on a ``width`` x ``height`` image, else ``ConfigError`` saying
    what to change."""
    problems = crop.problems(width, height)
    if problems:
        raise ConfigError(f"{source} {crop.as_list()} refused: " + "; ".join(problems))
    return crop


def make_valid(x0: float, y0: float, x1: float, y1: float, width: int, height: int) -> Crop:
    """The smallest valid region holding the box ``[x0, x1) x [y0, y1)`` as far as the image
    allows: clipped to the image, grown to 64 px and to within the aspect limit around its centre."""
    x0, y0, x1, y1 = max(0.0, x0), max(0.0, y0), min(float(width), x1), min(float(height), y1)
    w, h = max(x1 - x0, MODEL_INPUT), max(y1 - y0, MODEL_INPUT)
    w, h = max(w, h / MAX_ASPECT), max(h, w / MAX_ASPECT)
    w, h = min(w, width), min(h, height)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    left = int(np.clip(round(cx - w / 2), 0, width - round(w)))
    top = int(np.clip(round(cy - h / 2), 0, height - round(h)))
    return Crop(left, top, int(round(w)), int(round(h)))


def product_mask(with_product: np.ndarray, without: np.ndarray) -> np.ndarray:
    """Where a product in the hand changes the image: the difference, cleaned of specks."""
    diff = np.abs(with_product.astype(np.int16) - without.astype(np.int16)).max(axis=2) > PRODUCT_DIFF_LEVEL
    diff = cv2.morphologyEx(diff.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(diff)
    keep = [i for i in range(1, count) if stats[i, cv2.CC_STAT_AREA] >= MIN_PRODUCT_SHARE * diff.size]
    return np.isin(labels, keep)


def propose_inhand_crop(with_product: list[np.ndarray], without: np.ndarray) -> tuple[Crop, np.ndarray]:
    """The in-hand crop from frames with the product held at several suction offsets and one
    frame without it, all at the same arm pose; also the product mask it came from."""
    mask = np.zeros(without.shape[:2], bool)
    for frame in with_product:
        mask |= product_mask(frame, without)
    if not mask.any():
        raise CalibrationError(
            "the in-hand camera shows no difference between the frames with and without a product in "
            "the hand: check that the product was held, and that the camera looks at it"
        )
    ys, xs = np.nonzero(mask)
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    margin_x = max(MIN_MARGIN_PX, MARGIN_SHARE * (x1 - x0))
    margin_y = max(MIN_MARGIN_PX, MARGIN_SHARE * (y1 - y0))
    height, width = mask.shape
    return make_valid(x0 - margin_x, y0 - margin_y, x1 + margin_x, y1 + margin_y, width, height), mask


def preview_image(frame: np.ndarray, crop: Crop, caption: str = "") -> np.ndarray:
    """The full frame with the region drawn, and beside it the 64 x 64 model input (enlarged
    without smoothing, so its pixels show), RGB."""
    full = frame.copy()
    cv2.rectangle(full, (crop.x, crop.y), (crop.x + crop.w - 1, crop.y + crop.h - 1), PREVIEW_COLOUR, 2)
    height = full.shape[0]
    model_input = cv2.resize(crop.apply(frame), (height, height), interpolation=cv2.INTER_NEAREST)
    gap = np.full((height, 8, 3), 255, np.uint8)
    image = np.hstack([full, gap, model_input])
    if caption:
        strip = np.full((22, image.shape[1], 3), 255, np.uint8)
        cv2.putText(strip, caption, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        image = np.vstack([image, strip])
    return image


def overlay(frame: np.ndarray, layers: list[tuple[np.ndarray, tuple[int, int, int]]]) -> np.ndarray:
    """``frame`` with each boolean mask tinted in its RGB colour (to show what an auto crop saw)."""
    image = frame.astype(np.float32)
    for mask, colour in layers:
        image[mask] = 0.5 * image[mask] + 0.5 * np.array(colour, np.float32)
    return image.astype(np.uint8)


def save_png(path: Path, image: np.ndarray) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise ConfigError(f"{path}: could not write the image (is the folder writable?)")
    return path


def write_crop(product_path: Path, role: str, key: str, crop: Crop) -> None:
    """Store ``crop`` as ``crops.<role>.<key>`` in the product file, keeping its other keys and
    its comments; the file is validated before it is replaced."""
    document = read_yaml(product_path)
    if not isinstance(document, dict):
        raise ConfigError(f"{product_path}: not a product config (no mapping at the top)")
    crops = document.get("crops")
    if crops is None:
        crops = document["crops"] = CommentedMap()
    table = crops.get(role)
    if table is None:
        table = crops[role] = CommentedMap()
    values = CommentedSeq(crop.as_list())
    values.fa.set_flow_style()  # [x, y, w, h] on one line, as people write it
    table[key] = values
    try:
        ProductConfig.model_validate(document)
    except ValidationError as exc:
        raise ConfigError(format_errors(Path(product_path), document, ProductConfig, exc) + "\n(the file was left as it was)") from None
    write_yaml(product_path, document)
