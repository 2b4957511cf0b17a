"""``ihvs doctor`` on the real cell config (nothing is attached here: every device must be
reported unreachable, clearly and within its own timeouts), on a cell whose gripper is the
emulated EPick, and on the sim cell (all healthy)."""

from __future__ import annotations

import argparse
import re
import threading
import time
from pathlib import Path

import pytest
from ruamel.yaml import YAML

from ihvs.cli import doctor
from ihvs.config import load_cell
from ihvs.drivers.base import Device

ROOT = Path(__file__).resolve().parents[2]
REAL = ROOT / "configs" / "cells" / "real.yaml"
SIM = ROOT / "configs" / "cells" / "sim.yaml"
LINE = re.compile(r"^(?P<device>[\w ]+?) \((?P<what>.*)\): (?P<status>[A-Z ]+|ok) after (?P<s>[\d.]+) s$", re.MULTILINE)


def run_doctor(cell: Path, *extra) -> int:
    parser = argparse.ArgumentParser()
    doctor.add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["doctor", "--cell", str(cell), *extra])
    return args.run(args)


def statuses(out: str) -> dict[str, tuple[str, float]]:
    return {m["device"]: (m["status"], float(m["s"])) for m in LINE.finditer(out)}


def test_real_cell_reports_every_device_unreachable_within_its_timeouts(capsys):
    cell = load_cell(REAL)
    start = time.monotonic()
    code = run_doctor(REAL)
    elapsed = time.monotonic() - start
    out, err = capsys.readouterr()
    assert code == 1
    found = statuses(out)
    assert set(found) == {"arm", "gripper", "hand camera", "inhand camera"}
    assert all(status == "UNREACHABLE" for status, _s in found.values()), out
    # each device gives up within its own timeouts (plus scheduling slack)
    slack = 0.5
    assert found["arm"][1] <= cell.arm.connect_timeout_s + slack
    assert found["gripper"][1] <= cell.gripper.timeout_s * (cell.gripper.retries + 1) + slack
    assert found["hand camera"][1] <= cell.cameras.hand.timeout_s + slack
    assert elapsed < cell.arm.connect_timeout_s + 2 * cell.gripper.timeout_s * (cell.gripper.retries + 1) + 3.0
    # clear messages: what was tried and what to check
    assert "cannot reach the UR controller at 192.168.1.10" in out and "network cable" in out
    assert "192.168.1.10:54321" in out and "RS-485 URCap" in out
    assert "looking for serial 130322270001" in out and "looking for serial 130322270002" in out
    assert err.strip() == "doctor: 4 of 4 devices failed: arm, gripper, hand camera, inhand camera"


def test_doctor_is_registered_on_the_ihvs_command(capsys):
    from ihvs.cli import main

    assert main(["doctor", "--cell", str(REAL)]) == 1
    assert "4 of 4 devices failed" in capsys.readouterr().out


def _cell_with_emulated_gripper(tmp_path, port) -> Path:
    yaml = YAML(typ="rt")
    document = yaml.load(REAL.read_text())
    document["arm"]["host"] = "127.0.0.1"  # nothing listens on the RTDE ports here: refused at once
    document["gripper"]["host"] = "127.0.0.1"
    document["gripper"]["port"] = port
    path = tmp_path / "cell.yaml"
    with path.open("w") as f:
        yaml.dump(document, f)
    return path


def test_a_reachable_gripper_reports_its_state_and_the_rest_fail(tmp_path, epick, capsys):
    emulator, _server, link = epick
    code = run_doctor(_cell_with_emulated_gripper(tmp_path, link.port))
    out, err = capsys.readouterr()
    found = statuses(out)
    assert code == 1
    assert found["gripper"][0] == "ok" and found["arm"][0] == "UNREACHABLE"
    assert "    activated: False" in out and "    fault_text: no fault" in out
    assert err.strip() == "doctor: 3 of 4 devices failed: arm, hand camera, inhand camera"
    assert not any(address == 0x03E8 for _fc, address, _v in emulator.writes), "doctor must not command the gripper"


def test_a_gripper_fault_fails_the_check_with_its_meaning(tmp_path, epick, capsys):
    emulator, _server, link = epick
    emulator.inject_fault(0x8)
    run_doctor(_cell_with_emulated_gripper(tmp_path, link.port))
    out = capsys.readouterr().out
    assert statuses(out)["gripper"][0] == "FAULT"
    assert "! fault 0x8: over-temperature" in out


class _Hangs(Device):
    def __init__(self):
        super().__init__("stuck device")
        self.release = threading.Event()

    def _connect(self):
        self.release.wait(10)

    def _disconnect(self):
        pass

    def _health(self):
        return {}


def test_a_hanging_driver_is_cut_off_by_the_backstop():
    device = _Hangs()
    start = time.monotonic()
    check = doctor.check_device(device, "test", budget_s=0.2)
    assert time.monotonic() - start < 1.0
    assert check.status == "NO ANSWER" and "within 0.2 s" in check.problems[0]
    device.release.set()


def test_sim_cell_reports_every_device_healthy(capsys):
    pytest.importorskip("ihvs.sim.fakes", reason="ihvs.sim.fakes (SimArm, SimVacuumGripper, SimCamera) is not importable yet")
    code = run_doctor(SIM)
    out, _err = capsys.readouterr()
    found = statuses(out)
    assert code == 0, out
    assert set(found) == {"arm", "gripper", "hand camera", "inhand camera"}
    assert all(status == "ok" for status, _s in found.values()), out
    assert "doctor: all 4 devices answer" in out
