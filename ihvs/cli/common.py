"""Arguments and loading steps shared by several commands."""

from __future__ import annotations

import argparse
from pathlib import Path

from ihvs.config import CellConfig, ProductConfig, check_cell_product, load_cell, load_product


def add_cell(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--cell", required=True, type=Path, metavar="CELL_YAML", help="cell config, e.g. configs/cells/sim.yaml")


def add_product(parser: argparse.ArgumentParser, required: bool = True) -> None:
    parser.add_argument(
        "--product", required=required, type=Path, metavar="PRODUCT_YAML", help="product config, e.g. configs/products/led_package.yaml"
    )


def load_pair(cell_path: Path, product_path: Path, require_crops: bool = False) -> tuple[CellConfig, ProductConfig]:
    """Both configs, checked against each other (the workspace must hold the box and supply;
    with ``require_crops``, the product needs a crop for each configured camera and mode)."""
    cell, product = load_cell(cell_path), load_product(product_path)
    check_cell_product(cell, product, str(cell_path), str(product_path), require_crops=require_crops)
    return cell, product
