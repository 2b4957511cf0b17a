"""Benchmark: model inference for one frame on one thread, as the control loop runs it.

    python bench/encoder_latency.py [--model MODEL] [--frames 2000]

Times, per call: q(x | I) on a 64 x 64 input (``encode_hand``), the same from a full camera
frame including the crop, the goal from an in-hand image (``goal_from_inhand``) and the hand
reconstruction error. Without --model, a network with the default config and untrained weights
(the cost does not depend on the weights). Prints p50 and p99 and the peak resident memory.
Target: encode_hand p99 at most 5 ms.
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import numpy as np
import torch

from ihvs.crop import Crop
from ihvs.model import IhvsModel
from ihvs.model_config import load_model_config
from ihvs.networks import IhvsNet


def _untrained() -> IhvsModel:
    torch.set_num_threads(1)
    crops = {"hand": [100, 0, 170, 240], "inhand": [0, 20, 424, 160]}
    return IhvsModel(IhvsNet(load_model_config().resolved(10.0)), {"crops": crops, "product_name": "untrained"})


def _time(call, frames: int) -> np.ndarray:
    for _ in range(50):
        call()
    times = np.empty(frames)
    for i in range(frames):
        start = time.perf_counter()
        call()
        times[i] = time.perf_counter() - start
    return times * 1000.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", type=Path, default=None)
    parser.add_argument("--frames", type=int, default=2000)
    args = parser.parse_args()
    model = IhvsModel.load(args.model, threads=1) if args.model else _untrained()
    rng = np.random.default_rng(0)
    full = rng.integers(0, 256, (240, 424, 3), dtype=np.uint8)
    image64 = Crop.from_list([100, 0, 170, 240]).apply(full)
    calls = {
        "encode_hand (64x64 in)": lambda: model.encode_hand(image64),
        "crop + encode_hand (424x240 in)": lambda: model.encode_hand(model.hand_input(full)),
        "goal_from_inhand": lambda: model.goal_from_inhand(image64),
        "hand_reconstruction_error": lambda: model.hand_reconstruction_error(image64),
    }
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), {args.frames} calls each")
    for name, call in calls.items():
        ms = _time(call, args.frames)
        print(f"  {name:34s} p50 {np.percentile(ms, 50):.3f} ms  p99 {np.percentile(ms, 99):.3f} ms  max {ms.max():.2f} ms")
    print(f"peak memory {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
