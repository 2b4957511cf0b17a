"""``ihvs doctor``: ask every device of a cell whether it answers, and print what it reports.

    ihvs doctor --cell configs/cells/real.yaml

Each device is connected on its own, asked for its health (robot and safety mode, gripper state
and faults, camera serial and mode) and released again; the arm is never moved. Every device is
checked even when an earlier one fails. Exit code 0 when all answer without faults, 1 otherwise
(the last line names each device that failed).
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from dataclasses import dataclass, field

from ihvs.cli.common import add_cell
from ihvs.drivers.errors import ConnectionLostError, DeviceTimeoutError, UnreachableError
from ihvs.errors import IhvsError

# A device's own timeouts bound each check; this backstop only catches a driver that hangs anyway.
BACKSTOP_FACTOR = 2.0
BACKSTOP_MARGIN_S = 2.0


@dataclass
class Check:
    """The outcome for one device: ``ok``, or a status (UNREACHABLE, FAULT, ...) and the problems."""

    device: str
    description: str
    status: str = "ok"
    elapsed_s: float = 0.0
    health: dict = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def add_parser(sub) -> None:
    parser = sub.add_parser(
        "doctor",
        help="check that every device of a cell answers (never moves the arm)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_cell(parser)
    parser.add_argument(
        "--timeout",
        type=float,
        default=None,
        metavar="SECONDS",
        help="give up on a device after this long (default: twice its longest configured timeout, plus 2 s)",
    )
    parser.set_defaults(run=run)


def run(args) -> int:
    from ihvs.cell import open_cell
    from ihvs.config import CAMERA_ROLES, load_cell

    cell_config = load_cell(args.cell)
    if not getattr(args, "verbose", False):
        # pymodbus logs every refused frame at error level; the drivers' own errors say it better.
        logging.getLogger("pymodbus").setLevel(logging.CRITICAL)
    cell = open_cell(cell_config)
    pairs = [(cell.arm, cell_config.arm), (cell.gripper, cell_config.gripper)]
    pairs += [(cell.cameras[role], getattr(cell_config.cameras, role)) for role in CAMERA_ROLES]

    print(f"ihvs doctor: cell '{cell_config.name}' from {args.cell}")
    checks = []
    for device, config in pairs:
        budget = args.timeout if args.timeout is not None else backstop_s(config)
        # Sim devices run in this thread: they do no I/O to hang on, and their renderer's GL
        # context belongs to the thread that made it.
        check = check_device(device, describe(config), budget, threaded=not cell_config.is_sim)
        report(check)
        checks.append(check)

    failed = [c.device for c in checks if not c.ok]
    if failed:
        line = f"doctor: {len(failed)} of {len(checks)} devices failed: {', '.join(failed)}"
        print(line)
        print(line, file=sys.stderr)
        return 1
    print(f"doctor: all {len(checks)} devices answer")
    return 0


def backstop_s(config) -> float:
    timeouts = [v for k, v in config.model_dump().items() if k.endswith("timeout_s") and isinstance(v, (int, float))]
    return BACKSTOP_FACTOR * max(timeouts, default=5.0) + BACKSTOP_MARGIN_S


def describe(config) -> str:
    kind = config.type
    if kind == "ur3e_rtde":
        return f"ur3e_rtde at {config.host}"
    if kind == "epick":
        where = f"{config.host}:{config.port}" if config.transport == "rtu_tcp" else config.device
        return f"epick unit {config.unit_id} over {config.transport} {where}"
    serial = getattr(config, "serial", None)
    return f"{kind}, serial {serial}" if serial else kind


def check_device(device, description: str, budget_s: float, threaded: bool = True) -> Check:
    check = Check(device.name, description)
    outcome: dict = {}

    def work():
        try:
            device.connect()
            try:
                outcome["health"] = device.health()
            finally:
                device.disconnect()
        except Exception as exc:  # noqa: BLE001  (reported per device; the next one is still checked)
            outcome["error"] = exc

    start = time.monotonic()
    if threaded:
        worker = threading.Thread(target=work, name=f"doctor: {device.name}", daemon=True)
        worker.start()
        worker.join(budget_s)
        hung = worker.is_alive()
    else:
        work()
        hung = False
    check.elapsed_s = time.monotonic() - start
    if hung:
        check.status = "NO ANSWER"
        check.problems.append(f"{device.name} did not finish connecting within {budget_s:.1f} s")
    elif "error" in outcome:
        error = outcome["error"]
        check.status = _status_of(error)
        check.problems.append(str(error) if isinstance(error, IhvsError) else f"{type(error).__name__}: {error}")
    else:
        check.health = dict(outcome.get("health") or {})
        faults = list(check.health.pop("faults", []) or [])
        if faults:
            check.status = "FAULT"
            check.problems.extend(faults)
    return check


def _status_of(error: Exception) -> str:
    if isinstance(error, UnreachableError):
        return "UNREACHABLE"
    if isinstance(error, ConnectionLostError):
        return "LOST"
    if isinstance(error, DeviceTimeoutError):
        return "TIMEOUT"
    if isinstance(error, IhvsError):
        return "FAILED"
    return "ERROR"


def report(check: Check) -> None:
    print(f"{check.device} ({check.description}): {check.status} after {check.elapsed_s:.2f} s")
    for key, value in check.health.items():
        print(f"    {key}: {value}")
    for problem in check.problems:
        print(f"    ! {problem}")
