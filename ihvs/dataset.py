"""The collected dataset: full camera images, commands, poses and time stamps, one HDF5 file per
episode, and what the data was collected with.

Layout of a dataset directory::

    dataset.json             format, version, uid, seed, cell and product configs, camera serials
                             and colour modes, crop regions, collection settings
    episode_00000.h5         one finished episode (appears only when complete)
    episode_00001.h5
    .episode_00002.h5.partial   the episode being written; never read, replaced on --resume

Inside an episode file (T = walk steps, H x W = the camera's colour mode)::

    attrs                    index, suction_offset_mm, slot, goal_pose, dt_s, serials, modes
    hand/images              T+1 x H x W x 3 uint8  I_0 .. I_T; I_0 = I_g, taken at the goal pose
    hand/tcp_pose            T+1 x 6  the arm's TCP pose right after each frame was read
    hand/timestamp_s, frame_number, clock_s     camera clock, camera counter, cell clock
    inhand/images            1 x H x W x 3   I_z, at the goal pose
    inhand/tcp_pose, timestamp_s, frame_number, clock_s
    walk/velocity_sent       T x 6   u_t as the arm sent it (after clipping); it acts between
                                     hand/images[t] and hand/images[t+1]
    walk/velocity_requested  T x 6   the random draw (after reflection at the walk bound)
    walk/acceleration_m_s2   T       the acceleration each u_t was sent with (the ramp to it)
    walk/clock_s, deadline_slip_s    when u_t was sent, how late its step started
    walk/reflected           T x 2   which axes were reflected to keep the walk near the goal

Why HDF5 (h5py): chunked, compressed n-d arrays with typed attributes in one file, a stable
format readable from any language and tool (h5py, MATLAB, HDFView), and already a dependency.
Its weak spot, a file left broken by a crash during a write, is fenced off by writing each
episode to a hidden ``.partial`` name and renaming it into place only once it is complete, so a
crash, ``kill -9`` or Ctrl-C loses at most the episode in flight. Full images (not crops) are
kept so that a recalibrated crop needs no new collection.
"""

from __future__ import annotations

import json
import os
import re
import uuid
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ihvs.crop import Crop
from ihvs.errors import DataError

FORMAT = "ihvs-dataset"
EPISODE_FORMAT = "ihvs-episode"
VERSION = 1
META_FILE = "dataset.json"
_EPISODE = re.compile(r"^episode_(\d{5})\.h5$")
_COMPRESSION = dict(compression="gzip", compression_opts=1)  # ~15x smaller for rendered frames, ~2 ms a frame


def episode_name(index: int) -> str:
    return f"episode_{index:05d}.h5"


@dataclass
class FrameLog:
    """Frames from one camera with what was known when each was read."""

    images: np.ndarray  # N x H x W x 3 uint8
    tcp_pose: np.ndarray  # N x 6
    timestamp_s: np.ndarray  # N, camera clock
    frame_number: np.ndarray  # N, int64
    clock_s: np.ndarray  # N, cell clock at read


@dataclass
class Episode:
    """One episode of data collection, as recorded."""

    index: int
    suction_offset_mm: float
    slot: int
    goal_pose: np.ndarray  # 6, the TCP pose where I_g and I_z were taken
    dt_s: float
    hand: FrameLog
    inhand: FrameLog
    velocity_sent: np.ndarray  # T x 6
    velocity_requested: np.ndarray  # T x 6
    acceleration_m_s2: np.ndarray  # T, NaN where not recorded
    command_clock_s: np.ndarray  # T
    deadline_slip_s: np.ndarray  # T
    reflected: np.ndarray  # T x 2 bool
    attrs: dict[str, Any] = field(default_factory=dict)  # serials, modes, anything else recorded

    @property
    def steps(self) -> int:
        return int(self.velocity_sent.shape[0])

    def check(self) -> None:
        """Raise DataError if the arrays do not fit together."""
        t = self.steps
        problems = []
        if self.hand.images.shape[0] != t + 1:
            problems.append(f"{self.hand.images.shape[0]} hand frames for {t} commands (need {t + 1})")
        if self.inhand.images.shape[0] < 1:
            problems.append("no in-hand frame")
        for name in ("velocity_requested", "acceleration_m_s2", "command_clock_s", "deadline_slip_s", "reflected"):
            if getattr(self, name).shape[0] != t:
                problems.append(f"{name} has {getattr(self, name).shape[0]} rows for {t} commands")
        for role, log in (("hand", self.hand), ("inhand", self.inhand)):
            n = log.images.shape[0]
            if log.images.ndim != 4 or log.images.shape[-1] != 3 or log.images.dtype != np.uint8:
                problems.append(f"{role} images must be N x H x W x 3 uint8, got {log.images.shape} {log.images.dtype}")
            for name in ("tcp_pose", "timestamp_s", "frame_number", "clock_s"):
                if getattr(log, name).shape[0] != n:
                    problems.append(f"{role}/{name} has {getattr(log, name).shape[0]} rows for {n} frames")
        if problems:
            raise DataError(f"episode {self.index}: " + "; ".join(problems))


def _write_episode(path: Path, episode: Episode) -> None:
    with h5py.File(path, "w") as f:
        f.attrs.update(
            format=EPISODE_FORMAT, version=VERSION, index=episode.index, suction_offset_mm=episode.suction_offset_mm,
            slot=episode.slot, goal_pose=episode.goal_pose, dt_s=episode.dt_s, steps=episode.steps,
        )
        for key, value in episode.attrs.items():
            f.attrs[key] = value
        for role, log in (("hand", episode.hand), ("inhand", episode.inhand)):
            group = f.create_group(role)
            h, w = log.images.shape[1:3]
            group.create_dataset("images", data=log.images, chunks=(1, h, w, 3), **_COMPRESSION)
            for item in fields(FrameLog):
                if item.name != "images":
                    group.create_dataset(item.name, data=getattr(log, item.name))
        walk = f.create_group("walk")
        walk.create_dataset("velocity_sent", data=episode.velocity_sent)
        walk.create_dataset("velocity_requested", data=episode.velocity_requested)
        walk.create_dataset("acceleration_m_s2", data=episode.acceleration_m_s2)
        walk.create_dataset("clock_s", data=episode.command_clock_s)
        walk.create_dataset("deadline_slip_s", data=episode.deadline_slip_s)
        walk.create_dataset("reflected", data=episode.reflected)


def read_episode(path: Path, images: bool = True) -> Episode:
    """Read one episode file; ``images=False`` skips the pixels (fast listing). DataError if broken."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != EPISODE_FORMAT:
                raise DataError(f"{path}: not an ihvs episode file")
            if int(f.attrs.get("version", -1)) != VERSION:
                raise DataError(f"{path}: episode format version {f.attrs.get('version')}, this ihvs reads {VERSION}")
            logs = {}
            for role in ("hand", "inhand"):
                group = f[role]
                pixels = group["images"][()] if images else np.zeros((group["images"].shape[0], 0, 0, 3), np.uint8)
                logs[role] = FrameLog(
                    pixels, group["tcp_pose"][()], group["timestamp_s"][()], group["frame_number"][()], group["clock_s"][()]
                )
            known = {"format", "version", "index", "suction_offset_mm", "slot", "goal_pose", "dt_s", "steps"}
            steps = int(f["walk/velocity_sent"].shape[0])
            episode = Episode(
                index=int(f.attrs["index"]),
                suction_offset_mm=float(f.attrs["suction_offset_mm"]),
                slot=int(f.attrs["slot"]),
                goal_pose=np.asarray(f.attrs["goal_pose"], dtype=float),
                dt_s=float(f.attrs["dt_s"]),
                hand=logs["hand"],
                inhand=logs["inhand"],
                velocity_sent=f["walk/velocity_sent"][()],
                velocity_requested=f["walk/velocity_requested"][()],
                acceleration_m_s2=f["walk/acceleration_m_s2"][()] if "acceleration_m_s2" in f["walk"] else np.full(steps, np.nan),
                command_clock_s=f["walk/clock_s"][()],
                deadline_slip_s=f["walk/deadline_slip_s"][()],
                reflected=f["walk/reflected"][()],
                attrs={k: _plain(v) for k, v in f.attrs.items() if k not in known},
            )
    except DataError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise DataError(f"{path}: unreadable episode file ({exc}); delete it and run 'ihvs collect --resume'") from None
    if images:
        episode.check()
    return episode


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _write_json_atomic(path: Path, data: dict) -> None:
    tmp = path.with_name(f".{path.name}.partial")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _differences(old: Any, new: Any, prefix: str = "") -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        found = []
        for key in sorted(set(old) | set(new)):
            found += _differences(old.get(key), new.get(key), f"{prefix}.{key}" if prefix else str(key))
        return found
    return [] if old == new else [prefix or "(top level)"]


class DatasetWriter:
    """Writes episodes into a dataset directory, each one visible only once complete.

    ``meta`` describes the collection (configs, cameras, crops, seed, settings). A new directory
    gets it as ``dataset.json``; with ``resume`` an existing one must have been collected with the
    same settings (only the number of episodes may grow).
    """

    # Keys of ``meta`` that may differ on --resume: the target count, the crops (the images are
    # stored in full, so a crop recalibrated mid-collection changes nothing collected), and the
    # control loop's settings (collection runs on its own settings, stored under "collect").
    MUTABLE = ("episodes", "uid", "crops", "product.crops", "cell.control")

    def __init__(self, root: Path, meta: dict, resume: bool = False):
        self.root = Path(root)
        meta_path = self.root / META_FILE
        if meta_path.exists():
            existing = Dataset(self.root)
            if not resume:
                raise DataError(
                    f"{self.root} already holds a dataset ({len(existing)} episodes): pass --resume to continue "
                    "it, or choose a new --out"
                )
            wanted = json.loads(json.dumps(meta))
            changed = [
                key for key in _differences({k: existing.meta.get(k) for k in wanted}, wanted)
                if not any(key == m or key.startswith(m + ".") for m in self.MUTABLE)
            ]
            if changed:
                raise DataError(
                    f"{self.root} was collected with different settings ({', '.join(changed)}): --resume "
                    "needs the same cell, product, seed and settings; use a new --out for new settings"
                )
            self.meta = {**existing.meta, "episodes": max(int(meta.get("episodes", 0)), int(existing.meta.get("episodes", 0)))}
        else:
            if self.root.exists() and any(_EPISODE.match(p.name) for p in self.root.iterdir()):
                raise DataError(f"{self.root} holds episode files but no {META_FILE}: not a dataset this tool wrote")
            self.root.mkdir(parents=True, exist_ok=True)
            self.meta = {"format": FORMAT, "version": VERSION, "uid": uuid.uuid4().hex, **json.loads(json.dumps(meta))}
        _write_json_atomic(meta_path, self.meta)

    def completed(self) -> list[int]:
        """Indices of the finished episodes on disk."""
        return sorted(int(m.group(1)) for p in self.root.iterdir() if (m := _EPISODE.match(p.name)))

    def write(self, episode: Episode) -> Path:
        """Write one finished episode: to a hidden partial file, then renamed into place."""
        episode.check()
        final = self.root / episode_name(episode.index)
        partial = self.root / f".{final.name}.partial"
        _write_episode(partial, episode)
        _fsync(partial)
        os.replace(partial, final)
        _fsync(self.root)
        return final


class Dataset:
    """A dataset directory, read-only. Lists finished episodes; ignores the one in flight."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        meta_path = self.root / META_FILE
        if not meta_path.is_file():
            raise DataError(f"{self.root}: no {META_FILE}: not an ihvs dataset (make one with 'ihvs collect')")
        try:
            self.meta = json.loads(meta_path.read_text())
        except (OSError, ValueError) as exc:
            raise DataError(f"{meta_path}: unreadable ({exc})") from None
        if self.meta.get("format") != FORMAT:
            raise DataError(f"{meta_path}: not an ihvs dataset description")
        if self.meta.get("version") != VERSION:
            raise DataError(f"{meta_path}: dataset format version {self.meta.get('version')}, this ihvs reads {VERSION}")
        self.indices = sorted(int(m.group(1)) for p in self.root.iterdir() if (m := _EPISODE.match(p.name)))

    def __len__(self) -> int:
        return len(self.indices)

    @property
    def uid(self) -> str:
        return str(self.meta["uid"])

    def path(self, index: int) -> Path:
        return self.root / episode_name(index)

    def episode(self, index: int, images: bool = True) -> Episode:
        episode = read_episode(self.path(index), images)
        if episode.index != index:
            raise DataError(f"{self.path(index)}: holds episode {episode.index}, not {index}")
        return episode

    def camera(self, role: str) -> dict:
        """``{"serial", "width", "height"}`` of the camera that took this role's images."""
        return dict(self.meta["cameras"][role])

    def crop(self, role: str) -> Crop | None:
        """The crop region stored at collection time for this role, if the product had one."""
        values = self.meta.get("crops", {}).get(role)
        return Crop.from_list(values) if values else None

    def product(self):
        """The product config the data was collected with (validated)."""
        from ihvs.config import ProductConfig

        try:
            return ProductConfig.model_validate(self.meta["product"])
        except Exception as exc:  # noqa: BLE001  (pydantic's error, reworded)
            raise DataError(f"{self.root / META_FILE}: the stored product config does not validate: {exc}") from None
