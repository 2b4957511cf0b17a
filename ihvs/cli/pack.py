"""``ihvs pack``: sequential packing, the paper's Algorithm 1, on the real cell or the simulated one.

    ihvs pack --cell configs/cells/sim.yaml --product configs/products/led_package.yaml \\
        --model models/led.safetensors --stages 4

Stage n picks the next product at the supply and places it into slot n; slot 0 holds the product
a worker put there. On the simulated cell the scene is first prepared that way (one product in
the box, the rest at the supply); on the real cell that is the operator's job. The next stage
starts one slot pitch along X from where the last product was placed, on the slot row's Y from
the box layout (``--start-rule step``), or exactly there (``--start-rule literal``, Algorithm 1's
p_0 <- p_T). Any fault stops the arm; a
lost product or a servo that did not converge is never released.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ihvs.cli.common import add_cell, add_product, load_pair


def add_parser(sub) -> None:
    from ihvs.packing import START_RULES

    parser = sub.add_parser("pack", help="pack products into the box, stage by stage", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    add_cell(parser)
    add_product(parser)
    parser.add_argument("--model", required=True, type=Path, metavar="MODEL", help="model file written by 'ihvs train' (either method)")
    parser.add_argument("--stages", required=True, type=int, metavar="N", help="products to place (slots 1..N)")
    parser.add_argument("--start-rule", choices=START_RULES, default="step", help="where the next stage starts (default: step)")
    parser.add_argument("--json", type=Path, default=None, metavar="OUT", help="write the stages' summary as JSON")
    parser.add_argument("--tick-log", type=Path, default=None, metavar="JSONL", help="append every control tick as a JSON line")
    parser.set_defaults(run=run)


def run(args) -> int:
    from ihvs.cell import open_cell
    from ihvs.control import write_tick_log
    from ihvs.estimators import load_estimator
    from ihvs.packing import PackSettings, pack_sequence

    cell_config, product = load_pair(args.cell, args.product, require_crops=True)
    settings = PackSettings(stages=args.stages, start_rule=args.start_rule)
    settings.check(product)
    estimator = load_estimator(args.model, cell_config, product)
    summaries = []

    def report(stage) -> bool:
        summary = stage.summary()
        summaries.append(summary)
        print(
            f"stage {stage.stage}: slot {stage.slot}, {'converged' if summary['converged'] else 'tick limit'} after "
            f"{summary['ticks']} ticks, estimated error {summary['estimated_error_mm']:.2f} mm, "
            f"placed at {[round(v, 4) for v in summary['place_xy_m']]} m ({summary['seconds']:.1f} s)"
        )
        if args.tick_log is not None:
            write_tick_log(args.tick_log, stage.positioning.servo.log, {"stage": stage.stage, "method": estimator.method})
        return True

    with open_cell(cell_config, product) as cell:
        if cell.simulation is not None:
            from ihvs.model_faults import with_model_faults

            estimator = with_model_faults(estimator, cell)  # the cell config's sim.faults may hit the model too
            cell.simulation.reset_scene(filled=1)
        cell.gripper.activate()
        pack_sequence(cell, product, estimator, cell_config.control, settings, on_stage=report)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        document = {"product": product.name, "method": estimator.method, "start_rule": args.start_rule, "stages": summaries}
        args.json.write_text(json.dumps(document, indent=2) + "\n")
    print(f"placed {len(summaries)} of {args.stages} products ({estimator.method}, start rule {args.start_rule})")
    return 0
