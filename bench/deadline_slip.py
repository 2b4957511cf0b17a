"""Benchmark: deadline slip of the 2 Hz loop with the simulated cell paced in real time.

    python bench/deadline_slip.py --model out/demo/models/led_package_ihvs.safetensors [--ticks 120]

The cell runs with ``sim.realtime: true``: the sim clock then reports wall time and holds the
physics back to it, so rendering, physics and inference all cost real time, as the devices and
the computer would on the real cell. Slip is how late each
tick started against its deadline (wall clock). Prints p50, p99 and max slip (target: p99 at
most 5 ms), the missed deadlines, and the frame-to-command latency. The loop servos towards a
goal it cannot reach exactly (tolerance 1 um), so every tick does its full work.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from ihvs.cell import open_cell  # noqa: E402
from ihvs.config import load_cell, load_product, pose  # noqa: E402
from ihvs.control import camera_crop, servo  # noqa: E402
from ihvs.estimators import load_estimator  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=Path, required=True)
    parser.add_argument("--product", type=Path, default=REPO / "configs/products/led_package.yaml", help="product config")
    parser.add_argument("--cell", type=Path, default=REPO / "configs/cells/sim.yaml")
    parser.add_argument("--ticks", type=int, default=120)
    args = parser.parse_args()
    base = load_cell(args.cell)
    cell_config = base.model_copy(update={"sim": base.sim_world.model_copy(update={"realtime": True})})
    control = cell_config.control.model_copy(update={"tolerance_mm": 0.001, "max_ticks": args.ticks})
    product = load_product(args.product)
    estimator = load_estimator(args.model, cell_config, product, threads=1)
    with open_cell(cell_config, product) as cell:
        cell.gripper.activate()
        start = cell.arm.tcp_pose()[:2] + (0.008, -0.006)
        cell.arm.move_l(pose(start, product.servo_z_m))
        goal = estimator.goal(camera_crop(product, "inhand", cell.cameras["inhand"]).apply(cell.cameras["inhand"].read().image))
        wall = time.perf_counter()
        result = servo(cell, product, estimator, goal.mean_m, control)
        wall = time.perf_counter() - wall
    slips = result.slips_s[1:] * 1000.0  # tick 0 starts the schedule
    latency = result.latencies_s * 1000.0
    print(f"deadline slip at {control.rate_hz:g} Hz, sim paced in real time, {len(slips)} ticks in {wall:.1f} s wall:")
    print(f"  slip      p50 {np.percentile(slips, 50):6.2f} ms   p99 {np.percentile(slips, 99):6.2f} ms   max {slips.max():6.2f} ms   "
          f"missed {sum(r.missed for r in result.log)}")
    print(f"  latency   p50 {np.percentile(latency, 50):6.2f} ms   p99 {np.percentile(latency, 99):6.2f} ms   (frame received to command sent)")


if __name__ == "__main__":
    main()
