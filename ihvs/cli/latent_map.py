"""``ihvs latent-map``: the paper's Fig. 2, and how well the latent follows the TCP.

    ihvs latent-map --model models/led.safetensors --data data/led --out led_latent.png --json led_latent.json

Plots the latent means of the held-out hand images, coloured by the true displacement from the
goal (X as hue, Y as saturation), with the goals predicted from the in-hand images as stars.
The JSON gives, on the same episodes, R^2 and scale per axis of the latent against the TCP
displacement, and the goal-prediction error in mm (mean, std, n). Held-out episodes are the
ones the model's training kept out; on a dataset it was not trained on, every episode is used.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> None:
    parser = sub.add_parser(
        "latent-map", help="plot the latent space and measure it against the TCP", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--model", required=True, type=Path, metavar="MODEL", help="model file written by 'ihvs train'")
    parser.add_argument("--data", required=True, type=Path, metavar="DIR", help="dataset directory written by 'ihvs collect'")
    parser.add_argument("--out", required=True, type=Path, metavar="PNG", help="image to write")
    parser.add_argument("--json", type=Path, default=None, metavar="J", help="also write the figures as JSON")
    parser.set_defaults(run=run)


def run(args) -> int:
    from ihvs.latent_map import latent_map

    report = latent_map(args.model, args.data, args.out, args.json)
    fit, goal = report["latent_fit"], report["goal_error_mm"]
    print(
        f"wrote {args.out}" + (f" and {args.json}" if args.json else "") + f" ({report['episodes_used']} episodes, {report['frames']} frames): "
        f"R^2 x {fit['x']['r2']:.3f} y {fit['y']['r2']:.3f}, scale x {fit['x']['scale']:.3f} y {fit['y']['scale']:.3f}, "
        f"goal error {goal['mean']:.2f} +- {goal['std']:.2f} mm (n={goal['n']})"
    )
    return 0
