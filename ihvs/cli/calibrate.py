"""``ihvs calibrate``: the per-camera crop regions, and the camera-to-robot check.

    ihvs calibrate crop --cell configs/cells/sim.yaml --product configs/products/led_package.yaml --camera hand --auto --write
    ihvs calibrate crop --cell configs/cells/sim.yaml --product configs/products/led_package.yaml --camera inhand --roi 40,15,344,172
    ihvs calibrate check --cell configs/cells/sim.yaml --camera hand --product configs/products/cable_package.yaml

crop: takes the views that matter for the camera (in-hand: a product held over the box; hand: the
goal of a placement, the previous product in view), proposes a region (--auto) or takes one
(--roi), refuses one that cannot give a good 64 x 64 input, and writes a preview PNG (the full
frame with the region, and the model input). For the hand camera it then runs the stage check:
the goal views of stages 1 to 4 must look alike through the crop, compared with a 1 mm move.
--write stores the region in the product file under crops.<camera>."SERIAL@WxH".

check: steps the arm by a few mm in X and Y at low speed, measures the image shift, and reports
mm per pixel and the camera's rotation relative to the robot's axes. With --product it first goes
to the working view (hand: above the box with a product held; in-hand: just above a product at the
supply); without, it measures where the arm stands.

guard: computes the out-of-distribution guard's limits for an ihVS-NVAE model from the held-out
episodes of the data it was trained on and stores them in the model file ('ihvs train' does this
by itself; this is for older files or other quantiles).

    ihvs calibrate guard --model models/led.safetensors --data data/led

On the simulated cell each view is set up by resetting the world. On the real cell the command
says what to set up (products in the box, one in the hand) and waits for Enter before it moves.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ihvs.cli.common import add_cell, add_product, load_pair

ROLES = ("hand", "inhand")


def add_parser(sub) -> None:
    parser = sub.add_parser("calibrate", help="set the cameras' crop regions; check a camera against the robot",
                            description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")

    crop = actions.add_parser("crop", help="propose or take a camera's crop region, preview it, optionally store it",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_cell(crop)
    add_product(crop)
    _add_camera(crop)
    how = crop.add_mutually_exclusive_group(required=True)
    how.add_argument("--auto", action="store_true", help="propose the region from views the command takes")
    how.add_argument("--roi", metavar="X,Y,W,H", help="take this region (pixels of the full image: left, top, width, height)")
    crop.add_argument("--write", action="store_true", help="store the region in the product file (keeps its other keys and comments)")
    crop.add_argument("--out", type=Path, default=Path("calibration-preview"), metavar="DIR",
                      help="where the preview PNGs go (default: ./calibration-preview)")
    crop.add_argument("--no-stage-check", action="store_true", help="hand camera: skip the stage check")
    crop.add_argument("--stage-goal", action="append", default=[], metavar="K:X,Y",
                      help="the real cell's taught goal of stage K (1-4): TCP X,Y in metres where a centred product "
                           "lands in slot K; repeat per stage (default: from the product's box layout)")
    crop.set_defaults(run=run_crop)

    check = actions.add_parser("check", help="step the arm, measure a camera's scale and rotation against the robot",
                               description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_cell(check)
    _add_camera(check)
    add_product(check, required=False)
    check.add_argument("--step-mm", type=float, default=4.0, metavar="MM", help="step size in X and Y (0.5-5 mm, default 4)")
    check.set_defaults(run=run_check)

    guard = actions.add_parser("guard", help="calibrate a model's out-of-distribution guard on its held-out data",
                               description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    guard.add_argument("--model", required=True, type=Path, metavar="MODEL", help="ihVS-NVAE model file written by 'ihvs train'")
    guard.add_argument("--data", required=True, type=Path, metavar="DATA", help="the dataset it was trained on")
    guard.add_argument("--quantile", type=float, default=0.99, help="quantile of the held-out signals each limit starts from (default: 0.99)")
    guard.add_argument("--margin", type=float, default=1.5, help="factor on that quantile for the hand signals (default: 1.5)")
    guard.add_argument("--inhand-margin", type=float, default=2.0,
                       help="factor for the in-hand signals, estimated from one image per episode (default: 2.0)")
    guard.set_defaults(run=run_guard)


def _add_camera(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--camera", required=True, choices=ROLES, help="which camera: hand (into the box) or inhand (the held product)")


def _stage_goals(values: list[str]) -> dict[int, tuple[float, float]]:
    from ihvs.errors import ConfigError

    goals = {}
    for value in values:
        stage, _, xy = value.partition(":")
        try:
            k = int(stage)
            x, y = (float(v) for v in xy.split(","))
        except ValueError:
            raise ConfigError(f"--stage-goal {value!r}: write K:X,Y, e.g. 2:-0.06,0.30 (stage 2, robot X and Y in metres)") from None
        if not 1 <= k <= 4:
            raise ConfigError(f"--stage-goal {value!r}: the stage check covers stages 1 to 4")
        goals[k] = (x, y)
    return goals


def run_crop(args) -> int:
    from ihvs.calibration import capture
    from ihvs.calibration.crop import check_region, parse_roi, preview_image, save_png, write_crop
    from ihvs.calibration.scenes import stager_for
    from ihvs.calibration.stages import stage_check
    from ihvs.cell import open_cell
    from ihvs.crop import crop_key

    cell_config, product = load_pair(args.cell, args.product)
    role = args.camera
    camera = getattr(cell_config.cameras, role)
    key = crop_key(camera.serial, camera.width, camera.height)
    # A hand-given region is refused before anything moves.
    roi = check_region(parse_roi(args.roi), camera.width, camera.height, "--roi") if args.roi else None
    goals = _stage_goals(args.stage_goal)
    pngs = []
    with open_cell(cell_config, product) as cell:
        if cell.simulation is None:
            print("real cell: for each view this command says what to set up, and moves only after you press Enter")
        stager = stager_for(cell)
        if roi is None:
            result = (capture.auto_hand_crop if role == "hand" else capture.auto_inhand_crop)(cell, product, stager, goals)
            crop, frame = check_region(result.crop, camera.width, camera.height, "the proposed region"), result.frame
            for note in result.notes:
                print(f"  {note}")
            pngs.append(save_png(args.out / f"{role}_auto_masks.png", capture.mask_picture(result)))
        else:
            crop, frame = roi, capture.typical_view(cell, product, role, stager, goals)
        how = "proposed" if roi is None else "given"
        print(f"{role} crop for {key} ({how}): {crop.as_list()}  ({crop.w}x{crop.h} px -> 64x64)")
        caption = f"{product.name} {role} {key} crop {crop.as_list()}"
        pngs.insert(0, save_png(args.out / f"{role}_crop.png", preview_image(frame, crop, caption)))
        check = None
        if role == "hand" and not args.no_stage_check:
            check = stage_check(cell, product, crop, stager, goals)
    if check is not None:
        print("\n".join(check.report()))
        if check.warning():
            print(check.warning())
    print("preview: " + ", ".join(str(p) for p in pngs))
    if args.write:
        stored = product.crops.get(role, {}).get(key)
        write_crop(args.product, role, key, crop)
        print(f"stored crops.{role}.{key} = {crop.as_list()} in {args.product}")
        if stored is not None and list(stored) != crop.as_list():
            print(f"  (was {list(stored)}: models trained with the old crop no longer fit this product; retrain them)")
    return 0


def run_check(args) -> int:
    from ihvs.calibration.camera_check import assess, check_view, measure
    from ihvs.calibration.scenes import OperatorStager, go_to, stager_for
    from ihvs.cell import open_cell
    from ihvs.config import load_cell
    from ihvs.errors import ConfigError

    if args.product is not None:
        cell_config, product = load_pair(args.cell, args.product)
    else:
        cell_config, product = load_cell(args.cell), None
    role = args.camera
    camera = getattr(cell_config.cameras, role)
    crop = None
    if product is not None:
        try:
            crop = product.crop_for(role, camera.serial, camera.width, camera.height)
        except ConfigError:
            crop = None
    with open_cell(cell_config, product) as cell:
        if product is not None:
            scene, target = check_view(product, role)
            stager_for(cell).prepare(scene)
            go_to(cell.arm, target)
        elif cell.simulation is None:
            OperatorStager().confirm(
                f"The arm will step {args.step_mm:g} mm each way in X and Y from where it stands. The {role} camera must "
                "see a still, textured scene at its working distance (hand: the box with a product in it; in-hand: a "
                "product standing just below the pads)."
            )
        result = measure(cell, role, args.step_mm)
    lines, warnings = assess(result, product, crop)
    print("\n".join(lines + warnings))
    return 0


def run_guard(args) -> int:
    from ihvs.errors import ConfigError
    from ihvs.guard import calibrate_model_file

    if not 0 < args.quantile <= 1 or min(args.margin, args.inhand_margin) < 1:
        raise ConfigError(f"--quantile {args.quantile} must lie in (0, 1] and --margin {args.margin} and --inhand-margin "
                          f"{args.inhand_margin} be at least 1")
    calibration = calibrate_model_file(args.model, args.data, args.quantile, args.margin, args.inhand_margin)
    limits = ", ".join(f"{name} {value:.4g}" for name, value in calibration.limits.items())
    print(f"guard limits (q{calibration.quantile:g} x {calibration.margin:g} of {calibration.samples['hand']} hand frames, "
          f"x {calibration.inhand_margin:g} of "
          f"{calibration.samples['inhand']} in-hand images): {limits}")
    print(f"stored in {args.model}")
    return 0
