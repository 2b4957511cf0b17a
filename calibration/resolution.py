"""How fine the model input must resolve the scene for a product, from the play in its box."""

from __future__ import annotations

from ihvs.config import ProductConfig

# The half-play must span at least this many pixels of the 64 x 64 input: a position read to
# about half an input pixel then still ends inside the play, with margin for the model's error.
INPUT_PX_PER_HALF_PLAY = 2.0
TIGHT_HALF_PLAY_MM = 2.0  # the Cable package: 4 mm clearance per slot, +-2 mm of play


def half_play_mm(product: ProductConfig | None) -> float:
    """How far a product may land off its slot's centre and still fit (the tight package's when
    no product is given)."""
    return product.box.clearance_mm / 2.0 if product is not None else TIGHT_HALF_PLAY_MM


def needed_mm_per_input_px(product: ProductConfig | None) -> float:
    """The coarsest model-input pixel, in mm, that still positions ``product`` inside its play."""
    return half_play_mm(product) / INPUT_PX_PER_HALF_PLAY
