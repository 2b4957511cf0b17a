"""Fakes for the control loop's tests: a manual clock, and devices on the base interfaces that
record every call. The fake camera encodes nothing: the fake estimator reads the fake arm's
position directly, so the loop's timing and exit paths are tested without any model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ihvs.cell import BuildContext, Cell
from ihvs.config import ControlConfig, load_cell, load_product
from ihvs.control import Goal
from ihvs.drivers.base import Arm, Camera, ColorMode, Frame, FrameTimeoutError, GripperStatus, VacuumGripper, VacuumState

REPO = Path(__file__).resolve().parents[2]
SIM_CELL = REPO / "configs" / "cells" / "sim.yaml"


def product_file(name: str) -> Path:
    return REPO / "configs" / "products" / f"{name}.yaml"


class ManualClock:
    """Exact time: sleeping jumps to the deadline; ``work`` advances it as compute would."""

    def __init__(self, start: float = 50.0):
        self.t = start
        self.sleeps: list[float] = []

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.sleeps.append(t)
        self.t = max(self.t, t)

    def work(self, seconds: float) -> None:
        self.t += seconds


class FakeArm(Arm):
    """Integrates the commanded X/Y velocity over the clock's time."""

    def __init__(self, clock: ManualClock, limits, start_xy=(0.0, 0.25)):
        super().__init__("fake arm", limits)
        self.clock = clock
        self.position = np.array([*start_xy, 0.15])
        self.velocity = np.zeros(6)
        self.sent: list[np.ndarray] = []
        self.calls: list[str] = []
        self._since = clock.now()

    def _advance(self) -> None:
        now = self.clock.now()
        self.position = self.position + self.velocity[:3] * (now - self._since)
        self._since = now

    def _connect(self): pass
    def _disconnect(self): self._stop()
    def _health(self): return {}

    def _tcp_pose(self):
        self._advance()
        return np.array([*self.position, np.pi, 0.0, 0.0])

    def _speed_l(self, velocity, acceleration):
        self._advance()
        self.velocity = np.array(velocity, dtype=float)
        self.sent.append(self.velocity.copy())
        self.calls.append("speed_l")

    def _stop(self):
        self._advance()
        self.velocity = np.zeros(6)
        self.calls.append("stop")

    def _move_l(self, pose, speed, acceleration):
        self.position = np.array(pose[:3], dtype=float)
        self.calls.append("move_l")

    @property
    def stopped(self) -> bool:
        return bool(self.calls) and self.calls[-1] == "stop" and not self.velocity.any()


class FakeGripper(VacuumGripper):
    def __init__(self):
        super().__init__("fake gripper")
        self.holding = True
        self.releases = 0

    def _connect(self): pass
    def _disconnect(self): pass
    def _health(self): return {}
    def _activate(self, timeout_s): return self._status()

    def _grip(self, timeout_s):
        self.holding = True
        return self._status()

    def _release(self, active):
        self.releases += 1
        self.holding = False
        return self._status()

    def _status(self):
        return GripperStatus(True, self.holding, VacuumState.GRIPPING if self.holding else VacuumState.STANDBY, -78.0 if self.holding else 0.0)


class FakeCamera(Camera):
    """Frames at ``fps`` on the clock; ``repeat_after`` makes it deliver the same frame again,
    ``silent_after`` makes it deliver none (a frozen or unplugged camera)."""

    def __init__(self, clock: ManualClock, serial: str, width: int, height: int, fps: int = 30):
        super().__init__(f"fake camera {serial}", serial, ColorMode(width, height, fps))
        self.clock = clock
        self.reads = 0
        self.repeat_after: int | None = None
        self.silent_after: int | None = None
        self.read_cost_s = 0.0

    def _connect(self): pass
    def _disconnect(self): pass
    def _health(self): return {}

    def _read(self, timeout_s):
        self.reads += 1
        if self.silent_after is not None and self.reads > self.silent_after:
            self.clock.work(timeout_s)
            raise FrameTimeoutError(f"{self.name}: no frame within {timeout_s} s", self.name)
        self.clock.work(self.read_cost_s)
        fps = self.color_mode.fps
        number = int(self.clock.now() * fps)
        if self.repeat_after is not None and self.reads > self.repeat_after:
            number = self._last_frame_number
        image = np.zeros((self.color_mode.height, self.color_mode.width, 3), np.uint8)
        return Frame(image, number / fps, number, self.serial)


class FakeEstimator:
    """Reads the fake arm's true position (a perfect model), after ``cost_s`` of compute; a
    hook per call can raise or change the cost, to test the loop's reactions."""

    method = "fake"

    def __init__(self, arm: FakeArm, clock: ManualClock, goal_xy, cost_s: float = 0.005, noise_m: float = 0.0):
        self.arm, self.clock, self.goal_xy = arm, clock, np.asarray(goal_xy, dtype=float)
        self.cost_s = cost_s
        self.calls = 0
        self.on_call = None  # on_call(n) may raise, or return a compute time for this call
        self.rng = np.random.default_rng(0)
        self.noise_m = noise_m

    def hand_position(self, image64):
        assert image64.shape == (64, 64, 3)
        self.calls += 1
        cost = self.cost_s
        if self.on_call is not None:
            cost = self.on_call(self.calls) or cost
        self.clock.work(cost)
        x = self.arm.tcp_pose()[:2] + self.rng.normal(0.0, self.noise_m, 2)
        return x, np.full(2, 1e-4)

    def goal(self, inhand64):
        return Goal(self.goal_xy.copy(), np.full(2, 1e-4))


class FakeRig:
    def __init__(self, control: ControlConfig, start_xy=(0.0, 0.25), goal_xy=(0.004, 0.247)):
        cell_config = load_cell(SIM_CELL)
        self.product = load_product(product_file("led_package"))
        self.clock = ManualClock()
        self.arm = FakeArm(self.clock, cell_config.arm.limits, start_xy)
        self.gripper = FakeGripper()
        cameras = {
            role: FakeCamera(self.clock, getattr(cell_config.cameras, role).serial, 424, 240) for role in ("hand", "inhand")
        }
        self.camera = cameras["hand"]
        self.control = control
        self.cell = Cell(self.arm, self.gripper, cameras, self.clock, BuildContext(cell_config, self.product))
        self.estimator = FakeEstimator(self.arm, self.clock, goal_xy)
        self.cell.connect()


@pytest.fixture
def rig():
    """``rig(**control overrides)``: a connected fake cell, its estimator and control config."""
    made = []

    def make(start_xy=(0.0, 0.25), goal_xy=(0.004, 0.247), **control):
        base = dict(rate_hz=2.0, gain_per_s=1.2, max_speed_m_s=0.01, tolerance_mm=0.3, converge_ticks=2, max_ticks=40,
                    max_missed_deadlines=3, frame_timeout_s=0.5)
        made.append(FakeRig(ControlConfig(**{**base, **control}), start_xy, goal_xy))
        return made[-1]

    yield make
    for r in made:
        r.cell.disconnect()


# --- the simulated cell with a small trained model, shared by the tests that need one ---------
class OracleEstimator:
    """A test double reading the simulator's ground truth, with an optional bias: the TCP
    relative to the true place pose of the slot it is over. Lets the evaluation be checked
    against known errors; production code never reads ground truth."""

    method = "oracle"

    def __init__(self, world, bias_m=(0.0, 0.0)):
        self.world, self.bias = world, np.asarray(bias_m, dtype=float)

    def hand_position(self, image64):
        world = self.world
        tcp = world.tcp_pose()[:2]
        slots = np.array([world.slot_xy(k) for k in range(world.product.box.slots)])
        slot = slots[int(np.argmin(np.abs(slots[:, 0] - tcp[0])))]
        target = slot + (0.0, world.suction_offset_mm() / 1000.0)
        return tcp - target - self.bias, np.full(2, 1e-5)

    def goal(self, inhand64):
        return Goal(np.zeros(2), np.full(2, 1e-5))


class GoalImageEstimator:
    """A trained hand encoder with the goal taken from the encoding of a goal image I_g (the
    hand image at the true place pose), instead of the goal predictor."""

    method = "ihvs"

    def __init__(self, model, goal_m):
        self.model, self.goal_m = model, np.asarray(goal_m, dtype=float)

    def hand_position(self, image64):
        return self.model.encode_hand(image64)

    def goal(self, inhand64):
        return Goal(self.goal_m.copy(), np.full(2, 1e-4))


def small_model_config(path: Path, epochs: int) -> Path:
    """The default ihVS-NVAE config shrunk to train in about a minute on a small dataset."""
    from ihvs.yamlio import read_yaml, write_yaml

    document = read_yaml(REPO / "configs" / "models" / "ihvs.yaml")
    document["z_dim"] = 2
    document["network"]["encoder_channels"] = [8, 16, 16, 16]
    document["network"]["decoder_channels"] = [16, 16, 16, 8]
    document["network"]["decoder_hidden_units"] = 32
    document["training"].update(epochs=epochs, kl_warmup_epochs=4, threads=1)
    write_yaml(path, document)
    return path


@pytest.fixture
def goal_image_estimator():
    return GoalImageEstimator


@pytest.fixture
def oracle_eval(make_cell, sim_cell_config):
    """``oracle_eval(product, bias_mm, trials, sequences, stages)``: the evaluation report for an
    oracle estimator biased by ``bias_mm``."""
    from ihvs.evaluation import EvalSettings, evaluate_estimator

    def run(product, bias_mm, trials=2, sequences=1, stages=2, faults=None):
        cell = make_cell(sim_cell_config, product)
        estimator = OracleEstimator(cell.simulation, np.array(bias_mm) / 1000.0)
        settings = EvalSettings(trials=trials, sequences=sequences, stages=stages, faults=faults)
        return evaluate_estimator(sim_cell_config, product, estimator, settings, 10.0, cell=cell)

    return run


@pytest.fixture(scope="session")
def sim_led_dataset(tmp_path_factory) -> Path:
    """16 episodes of 20 steps in the simulated cell, collected with the real collection code."""
    from ihvs.cell import open_cell
    from ihvs.collect import collect

    out = tmp_path_factory.mktemp("control-data") / "led"
    product = load_product(product_file("led_package"))
    collect(open_cell(load_cell(SIM_CELL), product), product, out, episodes=16, seed=5, progress=False)
    return out


@pytest.fixture(scope="session")
def small_ihvs_model(tmp_path_factory, sim_led_dataset) -> Path:
    from ihvs.methods import train
    from ihvs.training import TrainRequest

    root = tmp_path_factory.mktemp("control-models")
    config = small_model_config(root / "small.yaml", epochs=40)
    return train("ihvs", TrainRequest(data=sim_led_dataset, out=root / "led_ihvs.safetensors", model_config=config, progress=False)).model_path


@pytest.fixture(scope="session")
def small_cfil_model(tmp_path_factory, sim_led_dataset) -> Path:
    from ihvs.methods import train
    from ihvs.training import TrainRequest

    out = tmp_path_factory.mktemp("control-models") / "led_cfil.safetensors"
    return train("cfil", TrainRequest(data=sim_led_dataset, out=out, epochs=5, progress=False)).model_path
