"""The baseline, CFIL + in-hand-view CNN (DESIGN.md section 5), trained from the same data.

    ihvs train --method cfil --data data/led --out models/led_cfil.safetensors
    ihvs eval --method cfil --model models/led_cfil.safetensors ...

Two regressors, each a small CNN with fully connected layers, trained separately:

- CNN 1, the position CNN: from the 64 x 64 hand crop, the offset from the current TCP to the
  zero-offset goal, the pose that would place a product held at its centre. Labels from the
  robot's own kinematics and the known suction offset ``d``:
  ``(goal_pose - d along Y) - tcp_pose``, for every hand frame of every episode.
- CNN 2, the in-hand CNN: from the 64 x 64 in-hand crop, the suction offset ``d`` (one image per
  episode), the correction for how the product hangs.

At run time the arm moves by CNN 1's offset estimated at the start pose (``approach:
one_shot``, the default; ``servo`` runs the 2 Hz loop on CNN 1's estimate instead), then by
CNN 2's correction along Y: the two estimates are made separately, so their errors add. Lengths are
millimetres inside the networks, metres at the interface. The model file has the same format
and safety as an ihVS-NVAE one (``ihvs.checkpoint``: safetensors, a checked digest, the crops,
cameras and product it was trained for), with ``method: cfil``.
"""

from __future__ import annotations

import json
import time
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from pydantic import Field
from torch import nn

import ihvs
from ihvs.checkpoint import check_compatible, read_checkpoint, save_checkpoint
from ihvs.config import CAMERA_ROLES, CellConfig, ProductConfig
from ihvs.control import Goal
from ihvs.crop import MODEL_INPUT, Crop
from ihvs.errors import CheckpointError, ConfigError, DataError
from ihvs.schema import StrictModel
from ihvs.yamlio import load_model

METHOD = "cfil"
MM_PER_M = 1000.0
DEFAULT_CFIL_CONFIG = Path(str(resources.files("ihvs.configs") / "models" / "cfil.yaml"))


class CfilNetworkConfig(StrictModel):
    encoder_channels: list[int] = Field([16, 32, 32, 32], min_length=1, max_length=5)
    hidden_units: int = Field(64, ge=2, le=1024)
    hidden_layers: int = Field(2, ge=1, le=8)
    leaky_slope: float = Field(0.01, ge=0, lt=1)
    head_scale_mm: float = Field(10.0, gt=0, le=1000)  # outputs of tens of mm from unit activations


class CfilTrainingConfig(StrictModel):
    learning_rate: float = Field(1e-3, gt=0, le=0.1)
    epochs: int = Field(60, ge=1, le=100_000)
    batch_size: int = Field(32, ge=2, le=4096)
    holdout_fraction: float = Field(0.17, ge=0, lt=1)
    threads: int = Field(2, ge=1, le=256)
    seed: int = 0


APPROACHES = ("one_shot", "servo")


class CfilConfig(StrictModel):
    name: str = METHOD
    # How CNN 1's estimate moves the arm: "one_shot", one straight move by the offset estimated
    # at the start pose (the baseline as described); "servo", the 2 Hz loop on its estimate.
    approach: Literal["one_shot", "servo"] = "one_shot"
    network: CfilNetworkConfig = CfilNetworkConfig()
    training: CfilTrainingConfig = CfilTrainingConfig()


def load_cfil_config(path: str | Path = DEFAULT_CFIL_CONFIG) -> CfilConfig:
    return load_model(Path(path), CfilConfig)


class Regressor(nn.Module):
    """64 x 64 RGB to ``outputs`` numbers in mm: stride-2 convs, flatten, an MLP."""

    def __init__(self, config: CfilNetworkConfig, outputs: int):
        super().__init__()
        from ihvs.networks import mlp

        layers: list[nn.Module] = []
        channels = 3
        for width in config.encoder_channels:
            layers += [nn.Conv2d(channels, width, kernel_size=4, stride=2, padding=1), nn.LeakyReLU(config.leaky_slope)]
            channels = width
        side = MODEL_INPUT >> len(config.encoder_channels)
        self.conv = nn.Sequential(*layers, nn.Flatten())
        self.head = mlp(channels * side * side, config.hidden_units, config.hidden_layers, outputs, config.leaky_slope)
        self.scale = config.head_scale_mm

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.scale * self.head(self.conv(images))


class CfilNet(nn.Module):
    def __init__(self, config: CfilConfig):
        super().__init__()
        self.config = config
        self.position = Regressor(config.network, 2)  # CNN 1: offset TCP -> zero-offset goal, mm
        self.offset = Regressor(config.network, 1)  # CNN 2: suction offset along Y, mm


class CfilEstimator:
    """The baseline as the loop's ``Estimator``: ``x_t`` is the TCP relative to the zero-offset
    goal (minus CNN 1's offset), the goal is that goal, the correction CNN 2's offset.
    ``approach`` tells the packing code to move once by the estimate or to servo on it."""

    method = METHOD

    def __init__(self, model: "CfilModel", approach: str):
        if approach not in APPROACHES:
            raise ConfigError(f"CFIL approach {approach!r} is not one of {', '.join(APPROACHES)}")
        self.model, self.approach = model, approach

    def hand_position(self, image64: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return -self.model.offset_to_goal(image64), np.zeros(0)  # a regressor gives no std

    def goal(self, inhand64: np.ndarray) -> Goal:
        return Goal(np.zeros(2), np.zeros(0), np.array([0.0, self.model.suction_offset(inhand64)]))


class CfilModel:
    method = METHOD

    def __init__(self, net: CfilNet, info: dict):
        self.net = net.eval()
        self.info = info
        self.crops = {role: Crop.from_list(info["crops"][role]) for role in CAMERA_ROLES}

    @classmethod
    def load(cls, path: str | Path, threads: int | None = 1) -> "CfilModel":
        tensors, info = read_checkpoint(path)
        if info.get("method") != METHOD:
            raise CheckpointError(f"{path}: a {info.get('method')!r} model, not a CFIL one")
        try:
            net = CfilNet(CfilConfig.model_validate(info["cfil_config"]))
            net.load_state_dict(tensors, strict=True)
        except Exception as exc:  # noqa: BLE001  (any mismatch: the file does not describe this network)
            raise CheckpointError(f"{path}: the weights or metadata do not fit the CFIL networks ({exc})") from None
        if threads is not None:
            torch.set_num_threads(threads)
        return cls(net, info)

    def save(self, path: str | Path) -> Path:
        return save_checkpoint(path, self.net.state_dict(), self.info)

    def check_compatible(self, cell: CellConfig, product: ProductConfig) -> None:
        check_compatible(self.info, cell, product, source=f"CFIL model for {self.info['product_name']}")

    def estimator(self, approach: str | None = None) -> CfilEstimator:
        """The run-time estimator; ``approach`` overrides the one stored with the model."""
        return CfilEstimator(self, approach or self.net.config.approach)

    def offset_to_goal(self, image64: np.ndarray) -> np.ndarray:
        """CNN 1: metres from the TCP to the zero-offset goal, from one 64 x 64 hand crop."""
        with torch.inference_mode():
            return self.net.position(_one(image64))[0].numpy().astype(float) / MM_PER_M

    def suction_offset(self, inhand64: np.ndarray) -> float:
        """CNN 2: the suction offset along Y in metres, from one 64 x 64 in-hand crop."""
        with torch.inference_mode():
            return float(self.net.offset(_one(inhand64))[0, 0]) / MM_PER_M


def _one(image64: np.ndarray) -> torch.Tensor:
    from ihvs.networks import to_input

    image = np.asarray(image64)
    if image.shape != (MODEL_INPUT, MODEL_INPUT, 3) or image.dtype != np.uint8:
        raise ValueError(f"expected one {MODEL_INPUT} x {MODEL_INPUT} x 3 uint8 image, got {image.shape} {image.dtype}")
    return to_input(image[None])


# --- training ------------------------------------------------------------------------------
def labels(inputs) -> tuple[np.ndarray, np.ndarray]:
    """CNN 1's labels per hand frame (E x T+1 x 2, mm) and CNN 2's per episode (E, mm)."""
    zero_offset_goal = inputs.goal_xy_m.copy()
    zero_offset_goal[:, 1] -= inputs.suction_offset_mm / MM_PER_M
    to_goal = (zero_offset_goal[:, None, :] - inputs.tcp_xy_m) * MM_PER_M
    return to_goal.astype(np.float32), inputs.suction_offset_mm.astype(np.float32)


def _fit_regressor(net: nn.Module, optimizer, images: torch.Tensor, targets: torch.Tensor, steps: int, config: CfilConfig, generator) -> float:
    """``steps`` Adam steps on random batches; returns the last batch's loss (mm^2)."""
    batch = min(config.training.batch_size, len(images))
    loss = torch.zeros(())
    net.train()
    for _ in range(steps):
        rows = torch.randint(len(images), (batch,), generator=generator)
        loss = nn.functional.mse_loss(net(images[rows]), targets[rows])
        if not torch.isfinite(loss):
            raise DataError(f"CFIL training diverged (loss {float(loss)}): lower training.learning_rate in the CFIL config")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    net.eval()
    return float(loss.detach())


def _errors_mm(net: nn.Module, images: torch.Tensor, targets: torch.Tensor) -> dict:
    with torch.no_grad():
        error = torch.linalg.vector_norm(net(images) - targets, dim=-1).numpy()
    return {"mean": float(error.mean()), "std": float(error.std()), "n": int(error.size)}


def train_cfil(request):
    """Train both CNNs on ``request.data``; the trainer ``ihvs.methods`` names ``"cfil"``."""
    from tqdm import tqdm

    from ihvs.dataset import Dataset
    from ihvs.model_config import DEFAULT_MODEL_CONFIG
    from ihvs.model_data import load_inputs, resolve_crops, split_episodes
    from ihvs.networks import to_input
    from ihvs.training import TrainResult, sidecar_paths

    dataset = Dataset(request.data)
    stored = dataset.product()
    product = request.product or stored
    if product.name != stored.name:
        raise DataError(f"{dataset.root} was collected for product {stored.name!r}, not {product.name!r}")
    # The train command's default model config is ihVS-NVAE's; this method has its own.
    config_path = DEFAULT_CFIL_CONFIG if Path(request.model_config) == DEFAULT_MODEL_CONFIG else Path(request.model_config)
    config = load_cfil_config(config_path)
    overrides = {k: v for k, v in (("epochs", request.epochs), ("seed", request.seed)) if v is not None}
    if overrides:
        training = CfilTrainingConfig.model_validate({**config.training.model_dump(), **overrides})
        config = config.model_copy(update={"training": training})
    crops = resolve_crops(dataset, request.product)
    train_ids, held_ids = split_episodes(dataset.indices, config.training.holdout_fraction, config.training.seed)
    if not train_ids:
        raise DataError(f"{dataset.root}: no episodes left to train on")
    train_inputs = load_inputs(dataset, crops, train_ids)
    to_goal, offsets = labels(train_inputs)
    hand = to_input(train_inputs.hand.reshape(-1, MODEL_INPUT, MODEL_INPUT, 3))
    inhand = to_input(train_inputs.inhand)
    hand_targets, offset_targets = torch.from_numpy(to_goal.reshape(-1, 2)), torch.from_numpy(offsets[:, None])

    previous = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(config.training.threads)
    torch.use_deterministic_algorithms(True)
    started = time.perf_counter()
    _, log_path = sidecar_paths(request.out)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    try:
        torch.manual_seed(config.training.seed)
        generator = torch.Generator().manual_seed(config.training.seed)
        net = CfilNet(config)
        optimizers = [torch.optim.Adam(part.parameters(), lr=config.training.learning_rate) for part in (net.position, net.offset)]
        steps = max(1, len(hand) // min(config.training.batch_size, len(hand)))
        held = _held_tensors(dataset, crops, held_ids) if held_ids else None
        history = []
        with log_path.open("w") as log_file:
            for epoch in tqdm(range(config.training.epochs), desc="train cfil", unit="epoch", disable=not request.progress):
                # CNN 2 sees one image per episode; it gets as many steps as CNN 1, so both train as long.
                entry = {
                    "epoch": epoch + 1,
                    "train": {
                        "position_mse_mm2": _fit_regressor(net.position, optimizers[0], hand, hand_targets, steps, config, generator),
                        "offset_mse_mm2": _fit_regressor(net.offset, optimizers[1], inhand, offset_targets, steps, config, generator),
                    },
                    "elapsed_s": time.perf_counter() - started,
                }
                if held is not None:
                    entry["heldout"] = {"position_error_mm": _errors_mm(net.position, *held[0]), "offset_error_mm": _errors_mm(net.offset, *held[1])}
                history.append(entry)
                log_file.write(json.dumps(entry) + "\n")
    finally:
        torch.set_num_threads(previous[0])
        torch.use_deterministic_algorithms(previous[1])
    seconds = time.perf_counter() - started
    info = {
        "method": METHOD, "ihvs_version": ihvs.__version__, "cfil_config": config.model_dump(mode="json"),
        "product_name": product.name, "product": product.model_dump(mode="json"),
        "cameras": {role: dataset.camera(role) for role in CAMERA_ROLES},
        "crops": {role: crops[role].as_list() for role in CAMERA_ROLES},
        "dataset": {"uid": dataset.uid, "path": str(dataset.root.resolve()), "train_episodes": train_ids, "heldout_episodes": held_ids},
        "training": {"seconds": seconds, "epochs": config.training.epochs, "last_epoch": history[-1]},
    }
    model_path = CfilModel(net, info).save(request.out)
    resolved_path, _ = sidecar_paths(request.out)
    _write_resolved(resolved_path, request, info)
    # TrainResult.heldout carries ihVS-NVAE's latent figures; the CFIL ones are in the log and the file.
    return TrainResult(model_path, resolved_path, log_path, config.training.epochs, seconds, {})


def _held_tensors(dataset, crops, held_ids):
    from ihvs.model_data import load_inputs
    from ihvs.networks import to_input

    inputs = load_inputs(dataset, crops, held_ids)
    to_goal, offsets = labels(inputs)
    hand = to_input(inputs.hand.reshape(-1, MODEL_INPUT, MODEL_INPUT, 3))
    return (hand, torch.from_numpy(to_goal.reshape(-1, 2))), (to_input(inputs.inhand), torch.from_numpy(offsets[:, None]))


def _write_resolved(path: Path, request, info: dict) -> None:
    from ruamel.yaml import YAML

    document = {
        "method": METHOD, "data": str(Path(request.data).resolve()), "model_file": str(Path(request.out).resolve()),
        "product": info["product_name"], "cameras": info["cameras"], "crops": info["crops"],
        "split": {k: info["dataset"][k] for k in ("uid", "train_episodes", "heldout_episodes")},
        "model": info["cfil_config"], "training_seconds": round(info["training"]["seconds"], 2),
    }
    yaml = YAML(typ="safe", pure=True)
    yaml.default_flow_style = None
    with path.open("w") as f:
        yaml.dump(json.loads(json.dumps(document)), f)
