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

Faults (--faults SPEC, or the cell config's sim.faults): each fault of the spec runs in its own
trials and sequences, armed anew before each positioning and at the start of each stage, with
triggers counted from there (``ihvs.sim.faults``: @reads=, @commands=, @moves=, @s=, @for=).
The report's fault_report says per fault: injected, detected, the arm still within one control
period (sim ground truth), products lost by the fault or lost or misplaced by ihvs, and the
success of the trials the fault did not reach. E.g. a vacuum leak 1.5 s into the transfer to
the box, one at the lift at the supply (re-gripped), a camera that freezes in the servo:

    ihvs eval ... --trials 4 --sequences 2 --stages 2 --json out/faults.json \
        --faults 'vacuum_loss@moves=3@s=1.5,vacuum_loss@moves=2,camera_freeze:hand@reads=3'

Guard (--guard-trials N): N single packing stages per scene (normal, wrong product, product
rotated in the hand, box moved) measure the OOD guard's false refusals and catches.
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
                        help="inject sim faults, each in its own trials, e.g. 'camera_freeze:hand@reads=5,vacuum_loss@moves=3@s=1.5'")
    parser.add_argument("--guard-trials", type=int, default=0, metavar="N", help="packing stages per OOD guard scene (default: 0, none)")
    parser.add_argument("--guard-yaw-deg", default="10", metavar="DEG[,DEG]", help="rotations in the hand the guard trials use (default: 10)")
    parser.add_argument("--guard-box-mm", type=float, default=20.0, metavar="MM", help="box displacement the guard trials use (default: 20)")
    parser.add_argument("--tick-log", type=Path, default=None, metavar="JSONL", help="append every control tick as a JSON line")
    parser.set_defaults(run=run)


def run(args) -> int:
    from ihvs.errors import ConfigError
    from ihvs.evaluation import EvalSettings, evaluate, summary_line

    cell_config, product = load_pair(args.cell, args.product, require_crops=True)
    try:
        yaws = tuple(float(v) for v in args.guard_yaw_deg.split(","))
    except ValueError:
        raise ConfigError(f"--guard-yaw-deg {args.guard_yaw_deg!r}: give degrees, e.g. 5,10") from None
    settings = EvalSettings(
        trials=args.trials, sequences=args.sequences, stages=args.stages, seed=args.seed,
        start_radius_mm=args.start_radius_mm, start_rule=args.start_rule, tick_log=args.tick_log, faults=args.faults,
        guard_trials=args.guard_trials, guard_yaw_deg=yaws, guard_box_mm=args.guard_box_mm,
    )
    report = evaluate(cell_config, product, args.model, settings, method=args.method, cfil_approach=args.cfil_approach)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(report, indent=2) + "\n")
    print(summary_line(report))
    if "fault_report" in report:
        from ihvs.fault_report import table

        print(table(report["fault_report"]))
    if "guard" in report:
        from ihvs.guard_report import guard_table

        print(guard_table(report["guard"]))
    print(f"wrote {args.json}")
    return 0
