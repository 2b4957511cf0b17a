"""``ihvs snapshot``: one frame from each camera, full and as the model sees it, plus the pose.

    ihvs snapshot --cell configs/cells/sim.yaml --product configs/products/led_package.yaml --out snap/

Writes ``<role>_full.png`` and ``<role>_input.png`` (the 64 x 64 crop) per camera and
``snapshot.json`` with the TCP pose, the camera serials, colour modes and crop regions.
Never moves the arm. A camera without a calibrated crop still gets its full image; the JSON
says why its model input is missing.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ihvs.cli.common import add_cell, add_product, load_pair


def add_parser(sub) -> None:
    parser = sub.add_parser("snapshot", help="save each camera's image and model input, and the TCP pose", description=__doc__,
                            formatter_class=argparse.RawDescriptionHelpFormatter)
    add_cell(parser)
    add_product(parser)
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="directory to write into (created)")
    parser.set_defaults(run=run)


def run(args) -> int:
    import cv2

    from ihvs.cell import open_cell
    from ihvs.config import CAMERA_ROLES
    from ihvs.errors import ConfigError

    cell_config, product = load_pair(args.cell, args.product)
    args.out.mkdir(parents=True, exist_ok=True)
    report = {"cell": cell_config.name, "product": product.name, "cameras": {}}
    with open_cell(cell_config, product) as cell:
        report["tcp_pose"] = [round(v, 6) for v in cell.arm.tcp_pose().tolist()]
        for role in CAMERA_ROLES:
            camera = cell.cameras[role]
            frame = camera.read(cell_config.control.frame_timeout_s)
            full = args.out / f"{role}_full.png"
            cv2.imwrite(str(full), cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
            mode = camera.color_mode
            entry = {
                "serial": frame.serial,
                "color_mode": {"width": mode.width, "height": mode.height, "fps": mode.fps},
                "frame_number": frame.frame_number,
                "timestamp_s": frame.timestamp_s,
                "full_image": full.name,
            }
            try:
                crop = product.crop_for(role, frame.serial, mode.width, mode.height, str(args.product))
            except ConfigError as exc:
                entry.update(crop=None, model_input=None, note=str(exc))
            else:
                model_input = args.out / f"{role}_input.png"
                cv2.imwrite(str(model_input), cv2.cvtColor(crop.apply(frame.image), cv2.COLOR_RGB2BGR))
                entry.update(crop=crop.as_list(), model_input=model_input.name)
            report["cameras"][role] = entry
    (args.out / "snapshot.json").write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}/: " + ", ".join(sorted(p.name for p in args.out.iterdir())))
    return 0
