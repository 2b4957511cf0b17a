"""``ihvs train``: train a model from a collected dataset.

    ihvs train --data data/led --out models/led.safetensors

Writes the model file, and next to it ``<model>.config.yaml`` (the resolved config it ran with)
and ``<model>.log.jsonl`` (training and held-out loss per epoch). Episodes are split into
training and held-out sets; the same seed gives the same model on the CPU. After a crop
recalibration, pass ``--product`` to train on the new crops without collecting again.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ihvs.methods import DEFAULT_METHOD, METHODS


def add_parser(sub) -> None:
    parser = sub.add_parser(
        "train", help="train a model on a collected dataset", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--data", required=True, type=Path, metavar="DIR", help="dataset directory written by 'ihvs collect'")
    parser.add_argument("--out", required=True, type=Path, metavar="MODEL", help="model file to write, e.g. models/led.safetensors")
    parser.add_argument("--epochs", type=int, default=None, help="override the model config's epochs")
    parser.add_argument("--seed", type=int, default=None, help="override the model config's seed")
    parser.add_argument("--method", choices=tuple(METHODS), default=DEFAULT_METHOD, help=f"what to train (default: {DEFAULT_METHOD})")
    parser.add_argument(
        "--model-config", type=Path, default=None, metavar="YAML", help="model config (default: configs/models/ihvs.yaml)"
    )
    parser.add_argument(
        "--product", type=Path, default=None, metavar="PRODUCT_YAML",
        help="take the crops from this product config instead of those stored with the data",
    )
    parser.set_defaults(run=run)


def run(args) -> int:
    from ihvs.config import load_product
    from ihvs.methods import train
    from ihvs.model_config import DEFAULT_MODEL_CONFIG
    from ihvs.training import TrainRequest

    request = TrainRequest(
        data=args.data, out=args.out, epochs=args.epochs, seed=args.seed,
        product=load_product(args.product) if args.product else None,
        model_config=args.model_config or DEFAULT_MODEL_CONFIG,
    )
    result = train(args.method, request)
    print(f"wrote {result.model_path} ({result.epochs} epochs in {result.seconds:.0f} s); config {result.config_path}, log {result.log_path}")
    held = result.heldout
    if held:
        fit = held["latent_fit"]
        print(
            f"held-out: loss {held['loss']:.6g}, latent R^2 x {fit['x']['r2']:.3f} y {fit['y']['r2']:.3f}, "
            f"scale x {fit['x']['scale']:.3f} y {fit['y']['scale']:.3f}, goal error {held['goal_error_mm']:.2f} mm"
        )
    return 0
