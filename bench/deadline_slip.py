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

import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from ihvs.cell import open_cell  # noqa: E402
from ihvs.config import pose  # noqa: E402
from ihvs.control import model_input, servo  # noqa: E402
from common import load_setup, model_parser  # noqa: E402

def main() -> None:
    parser = model_parser(__doc__)
    parser.add_argument("--ticks", type=int, default=120)
    args = parser.parse_args()
    cell_config, product, estimator = load_setup(args, threads=1, realtime=True)
    control = cell_config.control.model_copy(update={"tolerance_mm": 0.001, "max_ticks": args.ticks})
    with open_cell(cell_config, product) as cell:
        cell.gripper.activate()
        start = cell.arm.tcp_pose()[:2] + (0.008, -0.006)
        cell.arm.move_l(pose(start, product.servo_z_m))
        goal = estimator.goal(model_input(cell, product, "inhand", control))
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
