"""``ihvs eval``: positioning accuracy and sequential packing in the simulated cell, as the paper
measured them (DESIGN.md section 5).

    ihvs eval --cell configs/cells/sim.yaml --product configs/products/led_package.yaml \\
        --model models/led.safetensors --trials 30 --sequences 10 --json out/led_ihvs.json

Positioning: pick from slot 1 as in collection (random suction offset), keep that pose as the
true place pose, start at random within the trained region, servo; the error is the final TCP's
XY distance to the true pose. Sequential: one product pre-placed, four placed by the packing
code, each judged by the physics (on the floor, upright, inside its slot's clearance, touching
no wall or neighbour); a sequence stops at its first failure. The same --seed gives the same
trials. The JSON holds every trial and stage; --tick-log every control tick.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ihvs.cli.common import add_cell, add_product, load_pair


def add_parser(sub) -> None:
    from ihvs.packing import START_RULES

    parser = sub.add_parser("eval", help="measure positioning and sequential packing in the sim", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    add_cell(parser)
    add_product(parser)
    parser.add_argument("--model", required=True, type=Path, metavar="MODEL", help="model file written by 'ihvs train'")
    parser.add_argument("--method", choices=("ihvs", "cfil"), default="ihvs", help="the method the model file must hold (default: ihvs)")
    parser.add_argument("--trials", type=int, default=30, help="positioning trials (default: 30)")
    parser.add_argument("--sequences", type=int, default=10, help="packing sequences (default: 10)")
    parser.add_argument("--stages", type=int, default=4, help="products placed per sequence (default: 4)")
    parser.add_argument("--json", required=True, type=Path, metavar="OUT", help="report to write")
    parser.add_argument("--seed", type=int, default=0, help="seed of offsets and starts (default: 0)")
    parser.add_argument("--start-rule", choices=START_RULES, default="step", help="where each packing stage starts (default: step)")
    parser.add_argument("--start-radius-mm", type=float, default=None, metavar="MM",
                        help="positioning starts within +-MM per axis of the true pose (default: the training data's walk bound)")
    parser.add_argument("--cfil-approach", choices=("one_shot", "servo"), default=None,
                        help="how the baseline's position estimate moves the arm (default: the model's, one_shot)")
    parser.add_argument("--faults", default=None, metavar="SPEC",
                        help="inject sim faults before each trial and sequence, e.g. 'camera_freeze:hand@reads=5,vacuum_loss@s=8'")
    parser.add_argument("--tick-log", type=Path, default=None, metavar="JSONL", help="append every control tick as a JSON line")
    parser.set_defaults(run=run)


def run(args) -> int:
    from ihvs.evaluation import EvalSettings, evaluate, summary_line

    cell_config, product = load_pair(args.cell, args.product)
    settings = EvalSettings(
        trials=args.trials, sequences=args.sequences, stages=args.stages, seed=args.seed,
        start_radius_mm=args.start_radius_mm, start_rule=args.start_rule, tick_log=args.tick_log, faults=args.faults,
    )
    report = evaluate(cell_config, product, args.model, settings, method=args.method, cfil_approach=args.cfil_approach)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2) + "\n")
    print(summary_line(report))
    print(f"wrote {args.json}")
    return 0
