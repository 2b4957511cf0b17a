"""Benchmark: time to place one product with the packing code, simulated seconds and ticks.

    python bench/place_one.py --model out/demo/models/led_package_ihvs.safetensors [--sequences 2]

Runs whole packing sequences (one product pre-placed, four placed) in the simulated cell, each
product picked at the supply with a random offset along its long axis as the evaluation does,
so every stage has a new goal to find. Prints, per stage, the simulated seconds from the pick at the supply to the lift after release,
of which the servo took how many seconds and ticks, and the wall time.
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from ihvs.cell import open_cell  # noqa: E402
from ihvs.drivers.errors import DeviceError  # noqa: E402
from ihvs.errors import ControlError  # noqa: E402
from ihvs.packing import PackSettings, pack_sequence  # noqa: E402
from common import load_setup, model_parser  # noqa: E402

def main() -> None:
    parser = model_parser(__doc__)
    parser.add_argument("--sequences", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    cell_config, product, estimator = load_setup(args)
    rows = []
    rng = np.random.default_rng(args.seed)
    with open_cell(cell_config, product) as cell:
        cell.gripper.activate()
        for _ in range(args.sequences):
            cell.simulation.reset_scene(filled=1)
            wall = [time.perf_counter()]

            def stage_done(result) -> bool:
                now = time.perf_counter()
                rows.append((result.stage, result.seconds, result.positioning.servo.duration_s, result.positioning.servo.ticks, now - wall[0]))
                wall[0] = now
                return True

            try:
                offsets_m = rng.uniform(-1.0, 1.0, 4) * product.suction_offset_range_mm / 1000.0
                pack_sequence(cell, product, estimator, cell_config.control, PackSettings(stages=4), offsets_m, on_stage=stage_done)
            except (ControlError, DeviceError) as exc:
                print(f"  sequence stopped after {len(rows)} stages in all: {exc}")
    print(f"placing one product ({estimator.method}, {product.name}, {len(rows)} stages):")
    print("  stage  sim s  servo s  ticks  wall s")
    for stage, seconds, servo_s, ticks, wall_s in rows:
        print(f"  {stage:>5}  {seconds:5.1f}  {servo_s:7.1f}  {ticks:5d}  {wall_s:6.2f}")
    array = np.array([r[1:] for r in rows])
    print(f"  mean   {array[:, 0].mean():5.1f}  {array[:, 1].mean():7.1f}  {array[:, 2].mean():5.1f}  {array[:, 3].mean():6.2f}")


if __name__ == "__main__":
    main()
