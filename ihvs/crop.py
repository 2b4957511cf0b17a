"""Crop regions: the fixed, per-camera window of the full image the model sees, resized to
64 x 64 RGB. The crop is what makes every stage of a box look like the stage it was trained on.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

MODEL_INPUT = 64  # pixels, square, as in the paper
MAX_ASPECT = 4.0  # wider than this squeezes features below a pixel in the 64 x 64 input


@dataclass(frozen=True)
class Crop:
    x: int
    y: int
    w: int
    h: int

    @classmethod
    def from_list(cls, values) -> "Crop":
        x, y, w, h = (int(v) for v in values)
        return cls(x, y, w, h)

    def as_list(self) -> list[int]:
        return [self.x, self.y, self.w, self.h]

    def problems(self, width: int, height: int) -> list[str]:
        """Why this region cannot be used on a ``width`` x ``height`` image; empty if it can."""
        found = []
        if self.x < 0 or self.y < 0 or self.x + self.w > width or self.y + self.h > height:
            found.append(
                f"region x={self.x} y={self.y} w={self.w} h={self.h} reaches outside the "
                f"{width}x{height} image: keep 0 <= x, x+w <= {width}, 0 <= y, y+h <= {height}"
            )
        if self.w < MODEL_INPUT or self.h < MODEL_INPUT:
            found.append(
                f"region {self.w}x{self.h} px is smaller than the {MODEL_INPUT}x{MODEL_INPUT} model "
                f"input: make both sides at least {MODEL_INPUT} px"
            )
        if min(self.w, self.h) > 0 and max(self.w / self.h, self.h / self.w) > MAX_ASPECT:
            found.append(
                f"region {self.w}x{self.h} px has aspect {max(self.w / self.h, self.h / self.w):.1f}:1, "
                f"beyond {MAX_ASPECT:.0f}:1: the 64 x 64 input would squash it; make it squarer"
            )
        return found

    def apply(self, image: np.ndarray) -> np.ndarray:
        """The 64 x 64 x 3 uint8 model input from a full H x W x 3 image."""
        window = image[self.y : self.y + self.h, self.x : self.x + self.w]
        if window.shape[:2] != (self.h, self.w):
            raise ValueError(f"crop {self.as_list()} does not fit an image of shape {image.shape}")
        return cv2.resize(window, (MODEL_INPUT, MODEL_INPUT), interpolation=cv2.INTER_AREA)


def crop_key(serial: str, width: int, height: int) -> str:
    """How a crop is keyed in a product config: camera serial and colour mode."""
    return f"{serial}@{width}x{height}"
