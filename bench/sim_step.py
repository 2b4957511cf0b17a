"""Benchmark: one 2 Hz control step in the simulated cell, on one core.

    python bench/sim_step.py [--steps 200] [--product led_package]

A step is what the control loop costs the sim: a speed command, 0.5 s of physics (250 steps at
500 Hz with the Cartesian controller) and one frame from each camera. Prints the median and p99
wall time per step, the simulated-to-wall speed-up, and the peak resident memory.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import time
from pathlib import Path

# One core, and the software renderer on one thread, before anything loads them.
os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
os.environ["LP_NUM_THREADS"] = "1"
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from ihvs.cell import open_cell  # noqa: E402
from ihvs.config import load_cell, load_product  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--product", default="led_package")
    args = parser.parse_args()
    cell_config = load_cell(REPO / "configs/cells/sim.yaml")
    product = load_product(REPO / f"configs/products/{args.product}.yaml")
    rng = np.random.default_rng(0)
    with open_cell(cell_config, product) as cell:
        period = 1.0 / cell_config.control.rate_hz
        for role in ("hand", "inhand"):  # the first render builds the GL context: not a step
            cell.cameras[role].read()
        times = []
        deadline = cell.clock.now()
        for _ in range(args.steps):
            start = time.perf_counter()
            cell.arm.speed_l([*rng.uniform(-0.01, 0.01, 2), 0, 0, 0, 0])
            deadline += period
            cell.clock.sleep_until(deadline)
            cell.cameras["hand"].read()
            cell.cameras["inhand"].read()
            times.append(time.perf_counter() - start)
            # stay near the start so the walk never reaches the workspace edge
            if np.linalg.norm(cell.arm.tcp_pose()[:2] - product.slot_xy(1)) > 0.01:
                cell.simulation.reset_scene(filled=1, held=True)
                deadline = cell.clock.now()
    mode = cell_config.cameras.hand
    ms = sorted(t * 1000 for t in times)
    print(f"sim control step (0.5 s physics + 2 frames at {mode.width}x{mode.height}), one core, {args.steps} steps:")
    print(f"  median {statistics.median(ms):.2f} ms   p99 {ms[int(0.99 * (len(ms) - 1))]:.2f} ms   "
          f"speed-up {period * 1000 / statistics.median(ms):.0f}x real time")
    print(f"  peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
