"""Fixtures for the reliability tests: a connected sim cell, a ground-truth estimator (a test
double: production code never reads ground truth), an independent stop watch, and a small
ihVS-NVAE trained with the project's own commands, its OOD guard calibrated by 'ihvs train'."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ihvs.control import Goal

REPO = Path(__file__).resolve().parents[2]
SIM_CELL = REPO / "configs" / "cells" / "sim.yaml"
IHVS = str(Path(sys.executable).with_name("ihvs"))


def product_file(name: str) -> Path:
    return REPO / "configs" / "products" / f"{name}.yaml"


class TruthEstimator:
    """The TCP relative to where the held product belongs (slot of the nearest X, the true
    suction offset), read from the simulator: a perfect model, so failures are the faults'."""

    method = "truth"

    def __init__(self, world):
        self.world = world

    def hand_position(self, image64):
        world = self.world
        tcp = world.tcp_pose()[:2]
        slots = np.array([world.slot_xy(k) for k in range(world.product.box.slots)])
        slot = slots[int(np.argmin(np.abs(slots[:, 0] - tcp[0])))]
        offset = world.suction_offset_mm()
        target = slot + (0.0, (offset or 0.0) / 1000.0)
        return tcp - target, np.full(2, 1e-5)

    def goal(self, inhand64):
        return Goal(np.zeros(2), np.full(2, 1e-5))


class StandStill:
    """Samples the simulated TCP every 10 ms: the time from an instant to the first sample at
    which no motion is commanded and the TCP moves slower than 1 mm/s."""

    def __init__(self, world):
        self.world, self.samples = world, []
        world.add_step_hook(5, self._sample)

    def _sample(self):
        controller = self.world.controller
        idle = controller.protective_stop or not controller.moving
        still = idle and np.linalg.norm(self.world.tcp_velocity()[:3]) < 1e-3
        self.samples.append((self.world.time, still, idle, self.world.tcp_pose()[:3].copy()))

    def after(self, t: float) -> float | None:
        return next((s - t for s, still, _, _ in self.samples if s >= t and still), None)

    def moving_after(self, t: float) -> bool:
        """Whether, once at rest after ``t``, the arm was commanded to move again or moved by
        more than 0.5 mm (it must not after an abort)."""
        rest = self.after(t)
        if rest is None:
            return True
        later = [(idle, pos) for s, _, idle, pos in self.samples if s >= t + rest]
        return not all(idle for idle, _ in later) or float(np.linalg.norm(later[-1][1] - later[0][1])) > 5e-4


@pytest.fixture
def supply_cell(make_cell, sim_cell_config, led_config):
    """A connected sim cell: one product in the box, the next at the supply, gripper active."""
    cell = make_cell(sim_cell_config, led_config)
    cell.connect()
    cell.gripper.activate()
    cell.simulation.reset_scene(filled=1)
    return cell


@pytest.fixture
def truth():
    return TruthEstimator


@pytest.fixture
def stand_still():
    return StandStill


@pytest.fixture(scope="session")
def guarded_model(tmp_path_factory) -> tuple[Path, Path]:
    """(model, data): 60 LED episodes from 'ihvs collect' and a model from 'ihvs train' with
    the default config, which calibrates the OOD guard on the held-out episodes. The paper's 60
    episodes, not fewer: the in-hand decoder learns from one image per episode, and with fewer it
    reconstructs even normal held-out grips so loosely that the guard's limits stop telling
    another print from ours (about 6 minutes on this machine's CPU)."""
    root = tmp_path_factory.mktemp("reliability")
    data, model = root / "led", root / "led_ihvs.safetensors"
    env_cell, env_product = str(SIM_CELL), str(product_file("led_package"))
    commands = [
        [IHVS, "collect", "--cell", env_cell, "--product", env_product, "--episodes", "60", "--out", str(data), "--seed", "7"],
        [IHVS, "train", "--data", str(data), "--out", str(model)],
    ]
    for command in commands:
        done = subprocess.run(command, capture_output=True, text=True, timeout=900)
        assert done.returncode == 0, done.stderr[-3000:]
    return model, data
