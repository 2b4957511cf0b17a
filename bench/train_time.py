"""Benchmark: training ihVS-NVAE on a collected dataset, then its latent figures.

    python bench/train_time.py --data DIR [--out MODEL] [--model-config YAML] [--epochs E]

Runs the same code as 'ihvs train' with the default model config (on the threads it sets) and
then 'ihvs latent-map' on the held-out episodes. Prints the wall time, the peak resident memory,
and the held-out R^2 and scale per axis and the goal error. Targets on the 60-episode dataset:
at most 10 min and 2 GB on a 2-core machine; R^2 >= 0.95, scale within 10 % of 1, goal error
at most 1 mm mean.
"""

from __future__ import annotations

import argparse
import json
import resource
import tempfile
import time
from pathlib import Path

from ihvs.latent_map import latent_map
from ihvs.methods import train
from ihvs.model_config import DEFAULT_MODEL_CONFIG
from ihvs.training import TrainRequest


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=None, help="model file (default: a temporary one)")
    parser.add_argument("--model-config", type=Path, default=DEFAULT_MODEL_CONFIG)
    parser.add_argument("--epochs", type=int, default=None)
    parser.add_argument("--seed", type=int, default=None)
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="ihvs_bench_train_")) / "model.safetensors"
    started = time.perf_counter()
    result = train("ihvs", TrainRequest(data=args.data, out=out, epochs=args.epochs, seed=args.seed, model_config=args.model_config))
    wall = time.perf_counter() - started
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    report = latent_map(out, args.data, out.with_suffix(".png"), out.with_suffix(".json"))
    fit, goal = report["latent_fit"], report["goal_error_mm"]
    print(f"trained {result.epochs} epochs in {wall:.0f} s wall ({result.seconds:.0f} s in the epochs); peak memory {peak_mb:.0f} MB")
    print(
        f"held-out ({goal['n']} episodes, {report['frames']} frames): R^2 x {fit['x']['r2']:.4f} y {fit['y']['r2']:.4f}, "
        f"scale x {fit['x']['scale']:.4f} y {fit['y']['scale']:.4f}, goal error {goal['mean']:.3f} +- {goal['std']:.3f} mm, "
        f"control error {report['control_error_mm']['mean']:.3f} mm"
    )
    print(json.dumps({"model": str(out), "latent_map": str(out.with_suffix(".png")), "json": str(out.with_suffix(".json"))}))


if __name__ == "__main__":
    main()
