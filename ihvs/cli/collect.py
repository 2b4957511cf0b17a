"""``ihvs collect``: annotation-free data collection (DESIGN.md section 3), on the real cell or the
simulated one.

    ihvs collect --cell configs/cells/sim.yaml --product configs/products/led_package.yaml \\
        --episodes 60 --out data/led

Each episode picks the product from its slot with a random suction offset, records the goal
images, random-walks above the box and puts the product back. Finished episodes survive a
crash or Ctrl-C; ``--resume`` continues with the next one, with the draws an uninterrupted run
would have made. On the real cell, first fill the slot picked from and the one before it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ihvs.cli.common import add_cell, add_product, load_pair


def add_parser(sub) -> None:
    parser = sub.add_parser(
        "collect", help="collect training data: pick, random walk, put back", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_cell(parser)
    add_product(parser)
    parser.add_argument("--episodes", type=int, default=60, help="episodes the dataset should hold when done (default: 60)")
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="dataset directory (created)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the suction offsets and walk velocities (default: 0)")
    parser.add_argument("--resume", action="store_true", help="continue a dataset in DIR collected with the same settings")
    parser.add_argument("--steps", type=int, default=20, help="random-walk steps per episode (default: 20, the paper's 10 s at 2 Hz)")
    parser.add_argument(
        "--walk-bound-mm", type=float, default=12.0, metavar="MM",
        help="per axis, the walk is reflected to stay this close to the goal pose; keep it inside the "
        "start region the hand crop was calibrated for (default: 12)",
    )
    parser.set_defaults(run=run)


def run(args) -> int:
    import time

    from ihvs.cell import open_cell
    from ihvs.collect import CollectSettings, collect
    from ihvs.dataset import Dataset

    cell_config, product = load_pair(args.cell, args.product)
    settings = CollectSettings(steps=args.steps, walk_bound_mm=args.walk_bound_mm)
    started = time.perf_counter()
    written = collect(open_cell(cell_config, product), product, args.out, args.episodes, args.seed, args.resume, settings)
    total = len(Dataset(args.out))
    print(f"collected {len(written)} episodes in {time.perf_counter() - started:.1f} s; {args.out} holds {total} of {args.episodes}")
    return 0
