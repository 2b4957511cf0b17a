"""Benchmark: compute time of one control tick, frame in to command out, on one thread.

    python bench/control_tick.py --model out/demo/models/led_package_ihvs.safetensors [--product PRODUCT_YAML]

What a tick computes once its hand frame has arrived: crop and resize to 64 x 64, encode with the
model, the P-law and its clipping, and ``Arm.speed_l`` (the simulated arm's, which clips again).
Frames come from the simulated hand camera at random poses around slot 1; the camera's wait for a
frame is not part of the figure. Prints p50, p99 and max per part and in total (target: total p99
at most 10 ms), with torch on one thread and the process pinned to one core.
"""

from __future__ import annotations

import os
import time

os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
os.environ["LP_NUM_THREADS"] = "1"
os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from ihvs.cell import open_cell  # noqa: E402
from ihvs.config import pose  # noqa: E402
from ihvs.control import camera_crop, clip_xy, model_input  # noqa: E402
from common import load_setup, model_parser  # noqa: E402

def _ms(values) -> str:
    ms = np.asarray(values) * 1000.0
    return f"p50 {np.percentile(ms, 50):6.2f} ms   p99 {np.percentile(ms, 99):6.2f} ms   max {ms.max():6.2f} ms"


def main() -> None:
    parser = model_parser(__doc__)
    parser.add_argument("--ticks", type=int, default=1000)
    parser.add_argument("--frames", type=int, default=40)
    args = parser.parse_args()
    cell_config, product, estimator = load_setup(args, threads=1)
    torch.set_num_threads(1)
    control = cell_config.control
    rng = np.random.default_rng(0)
    with open_cell(cell_config, product) as cell:
        camera = cell.cameras["hand"]
        crop = camera_crop(product, "hand", camera)
        centre = cell.arm.tcp_pose()[:2].copy()
        frames = []
        for _ in range(args.frames):
            cell.arm.move_l(pose(centre + rng.uniform(-0.015, 0.015, 2), product.servo_z_m))
            frames.append(camera.read(control.frame_timeout_s))
        cell.arm.move_l(pose(centre, product.servo_z_m))
        goal = estimator.goal(model_input(cell, product, "inhand", control)).mean_m
        parts = {"crop": [], "encode": [], "law + speed_l": [], "total": []}
        for i in range(args.ticks + 20):
            frame = frames[i % len(frames)]
            t0 = time.perf_counter()
            image64 = crop.apply(frame.image)
            t1 = time.perf_counter()
            x, _ = estimator.hand_position(image64)
            t2 = time.perf_counter()
            velocity = np.zeros(6)
            # Scaled down so the arm hardly moves over the run; the cost is the same.
            velocity[:2] = 1e-3 * clip_xy(control.gain_per_s * (goal - x), control.max_speed_m_s)
            cell.arm.speed_l(velocity)
            t3 = time.perf_counter()
            if i >= 20:  # the first calls warm up torch's kernels
                for name, value in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t3 - t0)):
                    parts[name].append(value)
        cell.arm.stop()
    print(f"control tick compute ({estimator.method}, {product.name}, {args.ticks} ticks, torch threads {torch.get_num_threads()}, one core):")
    for name, values in parts.items():
        print(f"  {name:<14} {_ms(values)}")


if __name__ == "__main__":
    main()
