"""``ihvs demo``: the whole study in the simulated cell, both products, both methods.

    ihvs demo --out out/demo            # the full run (<= 30 min on two cores)
    ihvs demo --quick --out out/quick   # a smaller first look (<= 5 min)

For the LED and the Cable package: collect the training data, train ihVS-NVAE and the CFIL +
in-hand-view CNN baseline on it, draw the latent map, evaluate both (positioning accuracy and
sequential packing, judged by the physics), then print the paper's Table I with our figures
beside the paper's and the success rate after each stage. DIR receives the datasets, models,
reports, latent maps, the success-rate plot and every control tick (see ``ihvs.demo``). A
second run into the same DIR reuses the collected data.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub) -> None:
    parser = sub.add_parser("demo", help="collect, train, evaluate both methods on both products, print Table I",
                            description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="a smaller run: fewer episodes, epochs, trials and sequences")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR", help="output directory (default: out/demo or out/demo-quick)")
    parser.add_argument("--product", action="append", type=Path, default=None, metavar="PRODUCT_YAML",
                        help="a product to run (repeatable; default: both bundled products)")
    parser.add_argument("--jobs", type=int, default=None, help="products run in parallel (default: one per core, at most 2)")
    parser.set_defaults(run=run)


def run(args) -> int:
    from ihvs.demo import FULL, QUICK, run_demo
    from ihvs.errors import ConfigError

    if args.jobs is not None and args.jobs < 1:
        raise ConfigError("--jobs must be 1 or more")
    plan = QUICK if args.quick else FULL
    out = args.out or Path("out") / ("demo-quick" if args.quick else "demo")
    result = run_demo(out, plan, jobs=args.jobs, product_paths=args.product)
    print()
    print(result["table"])
    print()
    print(f"{plan.name} demo took {result['summary']['wall_s'] / 60:.1f} min; start rule {result['summary']['start_rule']}; wrote {out}/")
    return 0
