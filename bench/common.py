"""What the benchmarks that run a trained model in the simulated cell share: the --model,
--product and --cell arguments, and loading the configs and the estimator from them."""

from __future__ import annotations

import argparse
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def model_parser(doc: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=Path, required=True, help="a model file written by 'ihvs train'")
    parser.add_argument("--product", type=Path, default=REPO / "configs/products/led_package.yaml", help="product config")
    parser.add_argument("--cell", type=Path, default=REPO / "configs/cells/sim.yaml", help="cell config")
    return parser


def load_setup(args, threads: int | None = 1, realtime: bool = False):
    """(cell config, product config, estimator) from the parsed arguments; ``realtime`` paces
    the simulated cell in wall time (``sim.realtime``)."""
    from ihvs.config import load_cell, load_product
    from ihvs.estimators import load_estimator

    cell_config = load_cell(args.cell)
    if realtime:
        cell_config = cell_config.model_copy(update={"sim": cell_config.sim_world.model_copy(update={"realtime": True})})
    product = load_product(args.product)
    return cell_config, product, load_estimator(args.model, cell_config, product, threads=threads)
