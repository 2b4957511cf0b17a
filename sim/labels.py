"""Printed-label textures for the simulated products, generated from the product's label config.

MuJoCo stretches a 2-D texture over every face of a box, with a different orientation per face,
so the label is a 2-D pattern that tells position along both of its axes: a frame, ruler ticks
along every edge, a seeded grid of ink and accent blocks, and one large accent mark near a
corner. Where the pads sit along the product's long axis is therefore visible in the images.
"""

from __future__ import annotations

import cv2
import numpy as np

from ihvs.config import Label

TEXTURE_PX = 512


def label_texture(label: Label, jitter: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """A ``TEXTURE_PX`` square RGB uint8 label. ``jitter`` > 0 varies the colours by that
    relative amount (the cell's label_color_jitter knob), drawn from ``rng``."""
    background, ink, accent = (np.array(c, dtype=float) for c in (label.background_rgb, label.ink_rgb, label.accent_rgb))
    if jitter > 0:
        rng = rng or np.random.default_rng(0)
        background, ink, accent = (np.clip(c * (1 + rng.uniform(-jitter, jitter, 3)), 0, 255) for c in (background, ink, accent))
    ink_c, accent_c = tuple(int(v) for v in ink), tuple(int(v) for v in accent)
    n = TEXTURE_PX
    image = np.empty((n, n, 3), np.uint8)
    image[:] = background.astype(np.uint8)

    pattern = np.random.default_rng(label.pattern_seed)
    cells = 10
    cell = n // (cells + 2)
    origin = cell
    for row in range(cells):
        for col in range(cells):
            draw = pattern.random()
            if draw < 0.30:
                colour = ink_c
            elif draw < 0.42:
                colour = accent_c
            else:
                continue
            y0, x0 = origin + row * cell, origin + col * cell
            inset = int(pattern.integers(2, cell // 3))
            cv2.rectangle(image, (x0 + inset, y0 + inset), (x0 + cell - inset, y0 + cell - inset), colour, -1)

    # Ruler ticks on all four edges: fine position cues that do not repeat within a block.
    for i, t in enumerate(range(8, n - 8, 16)):
        length = 18 if i % 4 == 0 else 9
        for p0, p1 in (((t, 0), (t, length)), ((t, n - 1), (t, n - 1 - length)), ((0, t), (length, t)), ((n - 1, t), (n - 1 - length, t))):
            cv2.line(image, p0, p1, ink_c, 2)
    cv2.rectangle(image, (3, 3), (n - 4, n - 4), ink_c, 3)
    # One big asymmetric mark, so that the label has no symmetry that could alias a position.
    cv2.circle(image, (int(0.8 * n), int(0.22 * n)), n // 12, accent_c, -1)
    cv2.rectangle(image, (int(0.08 * n), int(0.80 * n)), (int(0.34 * n), int(0.90 * n)), ink_c, -1)
    return image
