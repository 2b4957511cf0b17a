"""Shared by the learning-core benchmarks: product configs with crops for the sim cameras.

The bundled product configs get their crops from calibration ('ihvs calibrate crop'); where a
product has none yet for the sim cell's cameras, the benchmarks use these regions (the ones the
tests use), written into a copy of the product config.
"""

from __future__ import annotations

from pathlib import Path

from ihvs.config import load_cell, load_product
from ihvs.crop import crop_key
from ihvs.yamlio import read_yaml, write_yaml

REPO = Path(__file__).resolve().parents[1]
SIM_CELL = REPO / "configs" / "cells" / "sim.yaml"
FALLBACK_CROPS = {
    "led_package": {"hand": [100, 0, 170, 240], "inhand": [0, 20, 424, 160]},
    "cable_package": {"hand": [60, 0, 185, 240], "inhand": [0, 30, 424, 195]},
}


def product_with_crops(name: str, workdir: Path) -> Path:
    """The bundled product config if it has crops for the sim cameras, else a copy with the fallback crops."""
    source = REPO / "configs" / "products" / f"{name}.yaml"
    cell, product = load_cell(SIM_CELL), load_product(source)
    keys = {role: crop_key(c.serial, c.width, c.height) for role, c in (("hand", cell.cameras.hand), ("inhand", cell.cameras.inhand))}
    if all(keys[role] in product.crops.get(role, {}) for role in keys):
        return source
    document = read_yaml(source)
    document["crops"] = {role: {keys[role]: FALLBACK_CROPS[name][role]} for role in keys}
    workdir.mkdir(parents=True, exist_ok=True)
    out = workdir / f"{name}.yaml"
    write_yaml(out, document)
    print(f"{name}: no calibrated sim crops; using {FALLBACK_CROPS[name]} ({out})")
    return out
