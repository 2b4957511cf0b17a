"""The fakes of the ur_rtde objects cannot drift from the installed library: every method the
driver touches exists on ``rtde_control.RTDEControlInterface`` / ``rtde_receive.RTDEReceiveInterface``
(/ ``rtde_control.AsyncOperationStatus``), and every call the driver made in a full session binds
to the library's own signature (read from the pybind11 docstrings)."""

from __future__ import annotations

import ast
import inspect
import re
import time
from pathlib import Path

import pytest

import ihvs.drivers.ur3e_rtde as driver_module
from ihvs.drivers.errors import ProtectiveStopError
from ihvs.drivers.ur3e_rtde import UR3eRTDEArm, UR3eRTDEConfig

rtde_control = pytest.importorskip("rtde_control", reason="ur_rtde is part of ihvs[hardware]; CI installs it")
rtde_receive = pytest.importorskip("rtde_receive")

LIBRARY = {
    "control": rtde_control.RTDEControlInterface,
    "receive": rtde_receive.RTDEReceiveInterface,
    "async_status": rtde_control.AsyncOperationStatus,
}
# How the driver's source names each object.
RECEIVERS = {"control": "control", "_control": "control", "receive": "receive", "_receive": "receive", "status": "async_status"}


def _split_top_level(text: str) -> list[str]:
    parts, depth, current = [], 0, ""
    for ch in text:
        if ch in "[(<{":
            depth += 1
        elif ch in "])>}":
            depth -= 1
        if ch == "," and depth == 0:
            parts.append(current.strip())
            current = ""
        else:
            current += ch
    if current.strip():
        parts.append(current.strip())
    return parts


def library_signatures(cls, name: str) -> list[inspect.Signature]:
    """The overloads pybind11 wrote into the docstring: 'name(self: T, a: t = d, ...) -> r'."""
    doc = getattr(cls, name).__doc__ or ""
    signatures = []
    for match in re.finditer(rf"^(?:\d+\. )?{re.escape(name)}\((.*)\) -> ", doc, re.MULTILINE):
        params = []
        for part in _split_top_level(match.group(1)):
            pname = part.split(":")[0].strip()
            default = object() if "=" in part else inspect.Parameter.empty
            params.append(inspect.Parameter(pname, inspect.Parameter.POSITIONAL_OR_KEYWORD, default=default))
        signatures.append(inspect.Signature(params))
    assert signatures, f"no signature found in the docstring of {cls.__name__}.{name}"
    return signatures


def driver_uses() -> dict[str, set[str]]:
    """Every attribute the driver's source reads on the ur_rtde objects, by object."""
    tree = ast.parse(Path(driver_module.__file__).read_text())
    used: dict[str, set[str]] = {k: set() for k in LIBRARY}
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute):
            continue
        value = node.value
        if isinstance(value, ast.Name) and value.id in RECEIVERS:
            used[RECEIVERS[value.id]].add(node.attr)
        elif isinstance(value, ast.Attribute) and isinstance(value.value, ast.Name) and value.value.id == "self" and value.attr in RECEIVERS:
            used[RECEIVERS[value.attr]].add(node.attr)
        elif isinstance(value, ast.Call) and isinstance(value.func, ast.Attribute) and value.func.attr == "getAsyncOperationProgressEx":
            used["async_status"].add(node.attr)
    return used


def test_every_method_the_driver_uses_exists_in_the_library():
    used = driver_uses()
    assert used["control"] >= {"speedL", "speedStop", "moveL", "setWatchdog", "kickWatchdog", "stopScript", "disconnect"}
    assert used["receive"] >= {"getActualTCPPose", "getTimestamp", "isProtectiveStopped", "isEmergencyStopped"}
    for who, names in used.items():
        missing = sorted(n for n in names if not hasattr(LIBRARY[who], n))
        assert not missing, f"the driver uses {who}.{missing}, which {LIBRARY[who].__name__} does not have"


def test_the_fakes_have_the_library_parameter_names(fake_rtde_classes):
    used = driver_uses()
    for who, fake in fake_rtde_classes.items():
        for name in used[who]:
            assert hasattr(fake, name), f"the fake {fake.__name__} lacks {name}, which the driver uses"
        for name, member in inspect.getmembers(fake, inspect.isfunction):
            if name.startswith("_"):
                continue
            fake_names = list(inspect.signature(member).parameters)[1:]
            library_names = [[p.name for p in s.parameters.values()][1:] for s in library_signatures(LIBRARY[who], name)]
            assert fake_names in library_names, f"{fake.__name__}.{name}{fake_names} vs library {library_names}"


def test_every_call_of_a_full_session_binds_to_the_library_signature(fake_rtde):
    config = UR3eRTDEConfig.model_validate(
        {
            "type": "ur3e_rtde",
            "host": "192.0.2.10",
            "watchdog_hz": 50,
            "receive_timeout_s": 0.05,
            "limits": {"workspace": {"min_m": [-0.25, 0.08, 0.03], "max_m": [0.30, 0.36, 0.30]}},
        }
    )
    arm = UR3eRTDEArm("arm", config, fake_rtde.control_factory, fake_rtde.receive_factory)
    with arm:
        arm.tcp_pose()
        arm.speed_l([0.01, 0, 0, 0, 0, 0])
        fake_rtde.receive.pose = [0.0, 0.37, 0.1, 3.14159, 0, 0]
        deadline = time.monotonic() + 1
        while arm.workspace_stops == 0 and time.monotonic() < deadline:
            time.sleep(0.005)
        fake_rtde.receive.pose = [0.0, 0.2, 0.1, 3.14159, 0, 0]
        arm.stop()
        arm.move_l([0.05, 0.2, 0.1, 3.14159, 0, 0])
        arm.health()
        fake_rtde.control.move_duration_s = 5.0
        start_move = fake_rtde.control.moveL

        def move_then_protective_stop(*args, **kwargs):
            # The stop comes once the move runs, so the driver must stop the move (stopL); set
            # before it, the monitor could see it first and no move would start at all.
            started = start_move(*args, **kwargs)
            fake_rtde.receive.protective = True
            return started

        fake_rtde.control.moveL = move_then_protective_stop
        with pytest.raises(ProtectiveStopError):
            arm.move_l([0.0, 0.2, 0.1, 3.14159, 0, 0])

    called = {(who, name) for who, name, _a, _k in fake_rtde.log.calls}
    for who, names in driver_uses().items():
        if who == "async_status":
            continue  # methods of a returned value, not recorded; checked by name above
        for name in names:
            assert (who, name) in called, f"the session never exercised {who}.{name}: extend it"
    for who, name, args, kwargs in fake_rtde.log.calls:
        signatures = library_signatures(LIBRARY[who], name)
        for signature in signatures:
            try:
                signature.bind(None, *args, **kwargs)  # None for self
                break
            except TypeError:
                continue
        else:
            pytest.fail(f"{who}.{name}(*{args!r}, **{kwargs!r}) fits none of {[str(s) for s in signatures]}")
