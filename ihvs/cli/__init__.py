"""The ``ihvs`` command: one subcommand per module in this package.

    ihvs snapshot --cell configs/cells/sim.yaml --product configs/products/led_package.yaml --out snap/

Each command module defines ``add_parser(subparsers)``, which sets ``run`` as the parser's
default; heavy imports (torch, mujoco) happen inside ``run`` so that ``ihvs --help`` is instant.
Errors ihvs raises on purpose are printed as one plain message (exit code 2); devices are
released by the commands' own ``with`` blocks on every exit path.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from ihvs.errors import IhvsError

# The explicit list of commands, in the order ``ihvs --help`` shows them.
COMMANDS = ("snapshot", "collect", "train", "latent-map", "calibrate", "doctor", "pack", "eval", "demo")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="ihvs", description="Box packing steered by ihVS-NVAE, on the real or the simulated cell.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log device and loop details")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"ihvs.cli.{name.replace('-', '_')}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.run(args) or 0)
    except IhvsError as exc:
        print(f"ihvs {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"ihvs {args.command}: interrupted; devices were stopped and released", file=sys.stderr)
        return 130
