"""Benchmark: data collection of the default 60 episodes in the simulated cell.

    python bench/collect_time.py [--product led_package] [--episodes 60] [--out DIR]

Runs the same code as 'ihvs collect' (pick, 20-step random walk at 2 Hz, put back, one HDF5
file per episode) and prints the wall time in total and per episode (median, p99), the
simulated time, the dataset size and the peak resident memory. Target: at most 60 s for 60
episodes on a 2-core machine.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
from learning_setup import SIM_CELL, product_with_crops  # noqa: E402

from ihvs.cell import open_cell  # noqa: E402
from ihvs.collect import collect  # noqa: E402
from ihvs.config import load_cell, load_product  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--product", default="led_package")
    parser.add_argument("--episodes", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="keep the dataset here (default: a temporary directory)")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="ihvs_bench_collect_"))
    out = args.out or work / "data"
    if out.exists():
        shutil.rmtree(out)
    product_path = product_with_crops(args.product, work)
    cell_config, product = load_cell(SIM_CELL), load_product(product_path)
    cell = open_cell(cell_config, product)
    started, started_epoch = time.perf_counter(), time.time()
    collect(cell, product, out, args.episodes, seed=args.seed, progress=False)
    wall = time.perf_counter() - started
    simulated = cell.clock.now()
    cell.simulation.close()
    # Each episode file appears when its episode is done: the gaps between them are episode
    # times (the first one includes building the scene and the renderers).
    done = sorted(p.stat().st_mtime for p in out.glob("episode_*.h5"))
    per_episode = np.diff([started_epoch, *done])
    size = sum(p.stat().st_size for p in out.iterdir())
    print(f"{args.product}: {args.episodes} episodes in {wall:.1f} s wall ({simulated:.0f} s simulated, {simulated / wall:.1f}x real time)")
    if per_episode.size:
        print(f"  per episode: median {statistics.median(per_episode) * 1000:.0f} ms, p99 {np.percentile(per_episode, 99) * 1000:.0f} ms")
    print(f"  dataset {size / 1e6:.1f} MB; peak memory {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")
    if args.out is None:
        shutil.rmtree(work)


if __name__ == "__main__":
    main()
