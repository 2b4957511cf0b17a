"""Benchmark: wall time of 'ihvs demo --quick' and of 'ihvs demo' on this machine.

    python bench/demo_time.py [--full] [--out DIR]

Runs the commands as a user would (a fresh output directory each, so nothing is reused) and
prints each one's wall time against its target (quick: 5 min; full: 30 min). The full run only
with --full: it takes most of half an hour.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGETS_MIN = {"quick": 5.0, "full": 30.0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--full", action="store_true", help="also time the full demo")
    parser.add_argument("--out", type=Path, default=None, help="keep the outputs here (default: a temporary directory)")
    args = parser.parse_args()
    root = args.out or Path(tempfile.mkdtemp(prefix="ihvs_demo_time_"))
    ihvs = Path(sys.executable).with_name("ihvs")
    for name in ("quick", "full") if args.full else ("quick",):
        out = root / name
        shutil.rmtree(out, ignore_errors=True)
        command = [str(ihvs), "demo", "--out", str(out)] + (["--quick"] if name == "quick" else [])
        started = time.perf_counter()
        subprocess.run(command, check=True)
        minutes = (time.perf_counter() - started) / 60.0
        print(f"ihvs demo{' --quick' if name == 'quick' else ''}: {minutes:.1f} min (target <= {TARGETS_MIN[name]:.0f} min)", flush=True)


if __name__ == "__main__":
    main()
