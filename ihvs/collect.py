"""Annotation-free data collection (DESIGN.md section 3), through the device interfaces only, so
the same code collects on the real cell and in the simulated one.

Per episode, with the slot ``settings.slot`` filled and the slot before it filled too (its
product's edge is what the hand camera's crop shows):

1. pick the product out of its slot with a random suction offset ``d`` in
   ``[-range, +range]`` mm along its long axis (robot Y): above ``slot_xy + (0, d)``, down onto
   its top face, grip, straight up to the servo height. That pose is the goal pose;
2. record ``I_0 = I_g`` (hand camera) and ``I_z`` (in-hand camera) there;
3. random walk: ``steps`` steps at ``rate_hz``, each step's X and Y velocity drawn uniformly from
   ``[-max_speed, +max_speed]``, sent through ``Arm.speed_l`` on a drift-free schedule; after each
   step a new hand frame with the TCP pose and time stamps;
4. stop, go back to the goal pose, lower straight down and release: the product is back in
   its slot for the next episode.

Keeping the walk centred: a component of the drawn velocity whose step would take the TCP more
than ``walk_bound_mm`` from the goal pose on that axis is reflected (its sign flipped) before
it is sent. The per-step range stays the paper's, the walk stays inside a square of
``2 * walk_bound_mm`` around the goal, and no episode drifts off into the box walls. The bound
must cover the region the controller starts from, and stay inside the region the hand crop
was calibrated for (the crop shows only what looks the same at every stage from every start
in it): the default, 12 mm, covers the calibration's +-10 mm start spread with 2 mm to spare.
Unbounded, the paper's walk reaches 20-25 mm, where a crop calibrated for 10 mm shows other
things, and the latent's fit there breaks down (LED, R^2 0.88 in Y instead of 0.998).

Randomness: episode ``i`` draws its offset and its velocities from
``SeedSequence([seed, i])``, all before it moves, so a resumed collection gets exactly the
draws an uninterrupted one would have had.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ihvs.cell import Cell
from ihvs.clock import Spinner
from ihvs.config import CAMERA_ROLES, CellConfig, ProductConfig, pose
from ihvs.crop import crop_key
from ihvs.dataset import DatasetWriter, Episode, FrameLog
from ihvs.drivers.base import Camera
from ihvs.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CollectSettings:
    """How an episode is run. Stored with the dataset."""

    steps: int = 20  # the paper: 10 s at 2 Hz
    rate_hz: float = 2.0
    max_speed_m_s: float = 0.01  # per axis, the paper's action range
    walk_bound_mm: float = 12.0  # per axis, around the goal pose (see the module docstring)
    slot: int = 1  # the slot picked from; the one before it holds the product the crop shows
    settle_s: float = 0.2  # after a move, before a frame counts (vibration, camera exposure)
    frame_timeout_s: float = 1.0

    def __post_init__(self) -> None:
        problems = []
        if not 1 <= self.steps <= 10_000:
            problems.append(f"steps {self.steps} must be 1..10000")
        if not 0 < self.rate_hz <= 30:
            problems.append(f"rate_hz {self.rate_hz} must be in (0, 30]")
        if not 0 < self.max_speed_m_s <= 0.05:
            problems.append(f"max_speed_m_s {self.max_speed_m_s} must be in (0, 0.05]")
        if self.walk_bound_mm * 1e-3 < self.max_speed_m_s / self.rate_hz:
            problems.append(f"walk_bound_mm {self.walk_bound_mm} is smaller than one step ({1e3 * self.max_speed_m_s / self.rate_hz:.1f} mm)")
        if self.slot < 1:
            problems.append("slot must be 1 or more: the slot before it must hold a product")
        if problems:
            raise ConfigError("collection settings: " + "; ".join(problems))

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class EpisodePlan:
    """The random draws of one episode, fixed before it starts."""

    index: int
    suction_offset_mm: float
    velocities_m_s: np.ndarray  # steps x 2, before reflection


def plan_episode(seed: int, index: int, settings: CollectSettings, offset_range_mm: float) -> EpisodePlan:
    rng = np.random.default_rng(np.random.SeedSequence([seed, index]))
    offset = float(rng.uniform(-offset_range_mm, offset_range_mm))
    velocities = rng.uniform(-settings.max_speed_m_s, settings.max_speed_m_s, size=(settings.steps, 2))
    return EpisodePlan(index, offset, velocities)


def reflect(position_xy, goal_xy, velocity_xy, dt_s: float, bound_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Flip each velocity component whose step would leave ``bound_m`` of the goal on that axis.
    Returns the velocity to send and which axes were flipped."""
    velocity = np.array(velocity_xy, dtype=float)
    ahead = np.asarray(position_xy, dtype=float) + dt_s * velocity - np.asarray(goal_xy, dtype=float)
    flipped = np.abs(ahead) > bound_m
    velocity[flipped] *= -1.0
    return velocity, flipped


def collection_meta(cell: CellConfig, product: ProductConfig, seed: int, episodes: int, settings: CollectSettings) -> dict:
    """What ``dataset.json`` records about a collection."""
    cameras, crops = {}, {}
    for role in CAMERA_ROLES:
        camera = getattr(cell.cameras, role)
        cameras[role] = {"serial": camera.serial, "width": camera.width, "height": camera.height}
        key = crop_key(camera.serial, camera.width, camera.height)
        crops[role] = list(product.crops.get(role, {}).get(key, ())) or None
    return {
        "seed": int(seed),
        "episodes": int(episodes),
        "cell": cell.model_dump(mode="json"),
        "product": product.model_dump(mode="json"),
        "cameras": cameras,
        "crops": crops,
        "collect": asdict(settings),
    }


class _FrameRecorder:
    """Reads new frames from one camera and keeps them with the TCP pose and the clock."""

    def __init__(self, cell: Cell, camera: Camera, timeout_s: float):
        self.cell, self.camera, self.timeout_s = cell, camera, timeout_s
        self.images, self.poses, self.stamps, self.numbers, self.clock = [], [], [], [], []

    def read(self) -> np.ndarray:
        frame = self.camera.read(self.timeout_s)
        tcp = self.cell.arm.tcp_pose()
        self.images.append(frame.image)
        self.poses.append(tcp)
        self.stamps.append(frame.timestamp_s)
        self.numbers.append(frame.frame_number)
        self.clock.append(self.cell.clock.now())
        return tcp

    def log(self) -> FrameLog:
        return FrameLog(
            np.stack(self.images).astype(np.uint8), np.array(self.poses, dtype=float), np.array(self.stamps, dtype=float),
            np.array(self.numbers, dtype=np.int64), np.array(self.clock, dtype=float),
        )


def _settle(cell: Cell, seconds: float) -> None:
    cell.clock.sleep_until(cell.clock.now() + seconds)


def run_episode(cell: Cell, product: ProductConfig, plan: EpisodePlan, settings: CollectSettings) -> Episode:
    """Pick, record the goal, random-walk, put back. The arm is stopped on every exit path; on an
    error the product stays in the hand (it is never released anywhere but its own slot)."""
    arm, gripper = cell.arm, cell.gripper
    goal_xy = product.slot_xy(settings.slot) + np.array([0.0, plan.suction_offset_mm / 1000.0])
    above = pose(goal_xy, product.servo_z_m)
    on_top = pose(goal_xy, product.box_pick_z_m)
    hand = _FrameRecorder(cell, cell.cameras["hand"], settings.frame_timeout_s)
    inhand = _FrameRecorder(cell, cell.cameras["inhand"], settings.frame_timeout_s)
    steps = settings.steps
    requested, sent, acceleration = np.zeros((steps, 6)), np.zeros((steps, 6)), np.zeros(steps)
    sent_at, slip, reflected = np.zeros(steps), np.zeros(steps), np.zeros((steps, 2), dtype=bool)
    try:
        arm.move_l(above)
        arm.move_l(on_top)
        gripper.grip()
        arm.move_l(above)  # straight up: this is the goal pose
        _settle(cell, settings.settle_s)
        inhand.read()  # I_z
        # The schedule starts just before I_0 is read, as every later step starts just before
        # its frame is read: each u_t then acts for one period between I_t and I_{t+1}.
        spinner = Spinner(cell.clock, settings.dt_s)
        tcp = hand.read()  # I_0 = I_g
        gripper.require_object()
        for t in range(steps):
            velocity, reflected[t] = reflect(tcp[:2], goal_xy, plan.velocities_m_s[t], settings.dt_s, settings.walk_bound_mm / 1000.0)
            requested[t, :2] = velocity
            command = arm.speed_l(requested[t])
            sent[t], acceleration[t] = command.velocity, command.acceleration
            sent_at[t] = cell.clock.now()
            slip[t] = spinner.wait()
            tcp = hand.read()  # I_{t+1}: after u_t acted for one period
            gripper.require_object()
        arm.stop()

        arm.move_l(above)
        arm.move_l(pose(goal_xy, product.place_z_m))
        gripper.release()
        arm.move_l(above)
    finally:
        arm.stop()
    return Episode(
        index=plan.index,
        suction_offset_mm=plan.suction_offset_mm,
        slot=settings.slot,
        goal_pose=above,
        dt_s=settings.dt_s,
        hand=hand.log(),
        inhand=inhand.log(),
        velocity_sent=sent,
        velocity_requested=requested,
        acceleration_m_s2=acceleration,
        command_clock_s=sent_at,
        deadline_slip_s=slip,
        reflected=reflected,
        attrs={
            "hand_serial": cell.cameras["hand"].serial,
            "inhand_serial": cell.cameras["inhand"].serial,
            "hand_mode": cell.cameras["hand"].color_mode.key,
            "inhand_mode": cell.cameras["inhand"].color_mode.key,
        },
    )


def collect(
    cell: Cell,
    product: ProductConfig,
    out: Path,
    episodes: int,
    seed: int = 0,
    resume: bool = False,
    settings: CollectSettings = CollectSettings(),
    progress: bool = True,
) -> list[int]:
    """Collect episodes into ``out`` until it holds ``episodes`` of them; returns those written now.

    ``cell`` is built but not connected (``open_cell``); it is connected here and released on
    every exit path. In the sim the scene is first set up the way an operator prepares the real
    cell (the slot and the one before it filled); on the real cell that is the operator's job.
    """
    if episodes < 1:
        raise ConfigError(f"--episodes {episodes}: collect at least one episode")
    writer = DatasetWriter(Path(out), collection_meta(cell.config, product, seed, episodes, settings), resume=resume)
    missing = [i for i in range(episodes) if i not in set(writer.completed())]
    if any(v is None for v in writer.meta["crops"].values()):
        log.warning("no crop calibrated for some camera in %s: the images are stored in full; train with --product after calibrating", product.name)
    if not missing:
        return []
    written = []
    from tqdm import tqdm

    bar = tqdm(total=episodes, initial=episodes - len(missing), unit="episode", desc="collect", disable=not progress)
    with cell:
        if cell.simulation is not None:
            cell.simulation.reset_scene(filled=settings.slot + 1)
        cell.gripper.activate()
        for index in missing:
            plan = plan_episode(seed, index, settings, product.suction_offset_range_mm)
            episode = run_episode(cell, product, plan, settings)
            writer.write(episode)
            written.append(index)
            bar.update(1)
    bar.close()
    return written
