"""From a collected dataset to model inputs: crop every frame to 64 x 64, gather the commands,
and split episodes into training and held-out sets.

The crops are the product's calibrated regions for the cameras that took the data, looked up by
camera serial and colour mode; by default the ones stored with the dataset, or a product config's
current ones (after a recalibration) when one is given.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ihvs.config import CAMERA_ROLES, ProductConfig
from ihvs.crop import Crop
from ihvs.dataset import Dataset
from ihvs.errors import ConfigError, DataError


@dataclass
class ModelInputs:
    """Cropped frames and commands of E episodes of T steps each."""

    episodes: np.ndarray  # E, dataset episode indices
    hand: np.ndarray  # E x T+1 x 64 x 64 x 3 uint8; hand[:, 0] is I_g
    inhand: np.ndarray  # E x 64 x 64 x 3 uint8, I_z
    u_m_s: np.ndarray  # E x T x 2, X/Y velocity sent between hand[:, t] and hand[:, t + 1]
    u_step_mean_m_s: np.ndarray  # E x T x 2, the mean over that step of the commanded velocity profile
    tcp_xy_m: np.ndarray  # E x T+1 x 2, TCP position at each hand frame (evaluation only)
    goal_xy_m: np.ndarray  # E x 2, TCP position at the goal pose (evaluation only)
    suction_offset_mm: np.ndarray  # E, the commanded suction offset (evaluation, baselines)

    @property
    def steps(self) -> int:
        return int(self.u_m_s.shape[1])

    def __len__(self) -> int:
        return int(self.episodes.shape[0])

    def subset(self, rows) -> "ModelInputs":
        rows = np.asarray(rows, dtype=int)
        return ModelInputs(*(getattr(self, name)[rows] for name in self.__dataclass_fields__))


def step_mean_velocity(sent: np.ndarray, acceleration: np.ndarray, dt_s: float) -> np.ndarray:
    """Mean velocity over each step of what the arm was told to do: speedL ramps linearly, at
    the acceleration the command was sent with, from the previous command (rest before the
    first) to the new one, and holds it. ``sent`` is T x 6, ``acceleration`` T; returns T x 6.

    With the cell's gentle 0.25 m/s^2 this differs from the sent velocity by up to 0.6 mm per
    0.5 s step, always in the direction of the change: dt times the sent velocity overstates
    the step by about 5 % on average, which the latent's scale would inherit.
    """
    previous = np.vstack([np.zeros((1, sent.shape[1])), sent[:-1]])
    change = sent - previous
    ramp_s = np.linalg.norm(change, axis=1) / acceleration
    done = ramp_s <= dt_s
    fraction = np.where(done, ramp_s / (2.0 * dt_s), 1.0 - dt_s / (2.0 * np.maximum(ramp_s, 1e-12)))
    # Ramp finished inside the step: the mean lags the new command by half the ramp time; not
    # finished: the velocity only got dt / ramp of the way, and its mean half of that.
    return sent - change * fraction[:, None]


def resolve_crops(dataset: Dataset, product: ProductConfig | None = None) -> dict[str, Crop]:
    """The crop per camera role for this dataset's cameras: from ``product`` if given, else the
    crops stored at collection time."""
    crops = {}
    for role in CAMERA_ROLES:
        camera = dataset.camera(role)
        if product is not None:
            try:
                crops[role] = product.crop_for(role, camera["serial"], camera["width"], camera["height"])
            except ConfigError as exc:
                raise DataError(str(exc)) from None
        else:
            crop = dataset.crop(role)
            if crop is None:
                raise DataError(
                    f"{dataset.root}: collected without a {role} crop for camera {camera['serial']}@"
                    f"{camera['width']}x{camera['height']}: calibrate the crop and pass --product PRODUCT_YAML "
                    "(the full images are stored, so no new collection is needed)"
                )
            crops[role] = crop
        problems = crops[role].problems(camera["width"], camera["height"])
        if problems:
            raise DataError(f"{role} crop {crops[role].as_list()}: " + "; ".join(problems))
    return crops


def load_inputs(dataset: Dataset, crops: dict[str, Crop], indices=None) -> ModelInputs:
    """Read and crop the episodes ``indices`` (default: all finished ones)."""
    indices = list(dataset.indices if indices is None else indices)
    if not indices:
        raise DataError(f"{dataset.root}: no finished episodes")
    hand, inhand, u, u_mean, tcp, goal, offset = [], [], [], [], [], [], []
    steps = None
    # Episodes that did not record the acceleration were sent with the arm's limit (the
    # default of Arm.speed_l).
    default_acceleration = float(dataset.meta["cell"]["arm"]["limits"]["max_acceleration_m_s2"])
    for index in indices:
        episode = dataset.episode(index)
        if steps is None:
            steps = episode.steps
        elif episode.steps != steps:
            raise DataError(f"{dataset.path(index)}: {episode.steps} steps, the other episodes have {steps}")
        hand.append(np.stack([crops["hand"].apply(image) for image in episode.hand.images]))
        inhand.append(crops["inhand"].apply(episode.inhand.images[0]))
        u.append(episode.velocity_sent[:, :2])
        acceleration = np.where(np.isfinite(episode.acceleration_m_s2), episode.acceleration_m_s2, default_acceleration)
        u_mean.append(step_mean_velocity(episode.velocity_sent, acceleration, episode.dt_s)[:, :2])
        tcp.append(episode.hand.tcp_pose[:, :2])
        goal.append(episode.goal_pose[:2])
        offset.append(episode.suction_offset_mm)
    return ModelInputs(
        episodes=np.array(indices, dtype=int),
        hand=np.stack(hand),
        inhand=np.stack(inhand),
        u_m_s=np.stack(u).astype(np.float32),
        u_step_mean_m_s=np.stack(u_mean).astype(np.float32),
        tcp_xy_m=np.stack(tcp),
        goal_xy_m=np.stack(goal),
        suction_offset_mm=np.array(offset, dtype=float),
    )


def split_episodes(indices, holdout_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """Training and held-out episode indices: a seeded shuffle, whole episodes on each side."""
    indices = sorted(int(i) for i in indices)
    n_held = int(round(len(indices) * holdout_fraction))
    if holdout_fraction > 0 and len(indices) >= 2:
        n_held = min(max(n_held, 1), len(indices) - 1)
    order = np.random.default_rng(seed).permutation(len(indices))
    held = sorted(indices[i] for i in order[:n_held])
    train = sorted(indices[i] for i in order[n_held:])
    return train, held
