"""Training ihVS-NVAE from a collected dataset, and what every training method shares.

    from ihvs.methods import train
    result = train("ihvs", TrainRequest(data=Path("data/led"), out=Path("models/led.safetensors")))

``ihvs.methods.METHODS`` maps a method name to its trainer; a trainer takes a ``TrainRequest``
and returns a ``TrainResult``. A new method (the CFIL baseline) is a new entry there, with its
own module. Every trainer writes, next to the model, the resolved config it ran with
(``<model>.config.yaml``) and one JSON line per epoch (``<model>.log.jsonl``), with the held-out
loss.

The ihVS-NVAE trainer: Adam at the configured learning rate, KL warm-up, episodes split into
training and held-out sets, deterministic on the CPU for a given seed (seeded torch and numpy
generators, deterministic algorithms, a fixed thread count).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
import torch

import ihvs
from ihvs.config import CAMERA_ROLES, ProductConfig
from ihvs.dataset import Dataset
from ihvs.errors import ConfigError, DataError
from ihvs.latent_map import evaluate
from ihvs.losses import TERMS, Batch, ihvs_loss
from ihvs.model import MM_PER_M, IhvsModel
from ihvs.model_config import DEFAULT_MODEL_CONFIG, ModelConfig, load_model_config
from ihvs.model_data import ModelInputs, load_inputs, resolve_crops, split_episodes
from ihvs.networks import IhvsNet, to_input


@dataclass(frozen=True)
class TrainRequest:
    """What to train from and where to write it. ``None`` keeps the model config's value."""

    data: Path
    out: Path
    epochs: int | None = None
    seed: int | None = None
    product: ProductConfig | None = None  # crops from this config instead of the dataset's
    model_config: Path = DEFAULT_MODEL_CONFIG
    progress: bool = True


@dataclass
class TrainResult:
    model_path: Path
    config_path: Path
    log_path: Path
    epochs: int
    seconds: float
    heldout: dict = field(default_factory=dict)  # the last epoch's held-out loss and fit


def sidecar_paths(out: Path) -> tuple[Path, Path]:
    """Where the resolved config and the per-epoch log of a model file go."""
    out = Path(out)
    stem = out.with_suffix("") if out.suffix else out
    return stem.with_name(stem.name + ".config.yaml"), stem.with_name(stem.name + ".log.jsonl")


def learning_rate(config: ModelConfig, epoch_progress: float) -> float:
    """Adam's rate at this point of training: a half cosine to ``final_lr_fraction`` of the start."""
    training = config.training
    fraction = min(max(epoch_progress / training.epochs, 0.0), 1.0)
    low = training.final_lr_fraction
    return training.learning_rate * (low + (1.0 - low) * 0.5 * (1.0 + math.cos(math.pi * fraction)))


def kl_weight(config: ModelConfig, epoch_progress: float) -> float:
    """Warm-up factor on every KL term: linear from ``kl_warmup_start`` to 1."""
    warmup = config.training.kl_warmup_epochs
    if warmup == 0 or epoch_progress >= warmup:
        return 1.0
    start = config.training.kl_warmup_start
    return start + (1.0 - start) * epoch_progress / warmup


class _Tensors:
    """Model inputs as float tensors, indexed by episode row."""

    def __init__(self, inputs: ModelInputs, config: ModelConfig):
        e, frames = inputs.hand.shape[:2]
        self.hand = to_input(inputs.hand.reshape(-1, *inputs.hand.shape[2:])).view(e, frames, 3, *inputs.hand.shape[2:4])
        self.inhand = to_input(inputs.inhand)
        u = inputs.u_step_mean_m_s if config.transition_velocity == "step_mean" else inputs.u_m_s
        self.u_mm_s = torch.as_tensor(u * MM_PER_M, dtype=torch.float32)
        self.episodes, self.steps = e, inputs.steps

    def batch(self, transitions: torch.Tensor, goals: torch.Tensor) -> Batch:
        e, t = transitions // self.steps, transitions % self.steps
        return Batch(
            hand_t=self.hand[e, t], hand_next=self.hand[e, t + 1], u_mm_s=self.u_mm_s[e, t],
            inhand=self.inhand[goals], goal_hand=self.hand[goals, 0], transitions_per_episode=self.steps,
        )

    def everything(self) -> Batch:
        return self.batch(torch.arange(self.episodes * self.steps), torch.arange(self.episodes))


def _as_floats(terms: dict[str, torch.Tensor], loss: torch.Tensor) -> dict[str, float]:
    return {"loss": float(loss.detach()), **{k: float(v.detach()) for k, v in terms.items()}}


def train_ihvs(request: TrainRequest) -> TrainResult:
    """Train ihVS-NVAE on ``request.data`` and write the checkpoint to ``request.out``."""
    dataset = Dataset(request.data)
    stored_product = dataset.product()
    product = request.product or stored_product
    if product.name != stored_product.name:
        raise DataError(f"{dataset.root} was collected for product {stored_product.name!r}, not {product.name!r}")
    config = load_model_config(request.model_config).resolved(product.suction_offset_range_mm)
    overrides = {k: v for k, v in (("epochs", request.epochs), ("seed", request.seed)) if v is not None}
    config = config.with_training(**overrides) if overrides else config
    collected_dt = 1.0 / float(dataset.meta["collect"]["rate_hz"])
    if abs(collected_dt - config.dt_s) > 1e-9:
        raise ConfigError(f"model config dt_s {config.dt_s} s, but {dataset.root} was collected at {collected_dt} s per step")
    crops = resolve_crops(dataset, request.product)
    train_ids, held_ids = split_episodes(dataset.indices, config.training.holdout_fraction, config.training.seed)
    if not train_ids:
        raise DataError(f"{dataset.root}: no episodes left to train on")
    info = {
        "method": "ihvs",
        "ihvs_version": ihvs.__version__,
        "model_config": config.model_dump(mode="json"),
        "product_name": product.name,
        "product": product.model_dump(mode="json"),
        "cameras": {role: dataset.camera(role) for role in CAMERA_ROLES},
        "crops": {role: crops[role].as_list() for role in CAMERA_ROLES},
        "dataset": {"uid": dataset.uid, "path": str(dataset.root.resolve()), "train_episodes": train_ids, "heldout_episodes": held_ids},
    }
    train_inputs = load_inputs(dataset, crops, train_ids)
    held_inputs = load_inputs(dataset, crops, held_ids) if held_ids else None

    previous_threads = torch.get_num_threads()
    previous_deterministic = torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(config.training.threads)
    torch.use_deterministic_algorithms(True)
    try:
        net, history, seconds = _fit(config, train_inputs, held_inputs, info, request)
    finally:
        torch.set_num_threads(previous_threads)
        torch.use_deterministic_algorithms(previous_deterministic)

    info["training"] = {"seconds": seconds, "epochs": config.training.epochs, "last_epoch": history[-1]}
    model = IhvsModel(net, info)
    if held_inputs is not None:
        # The OOD guard's limits, from frames the network never trained on (ihvs.guard).
        from ihvs.guard import calibrate

        hand = held_inputs.hand.reshape(-1, *held_inputs.hand.shape[2:])
        info["guard"] = calibrate(model, hand, held_inputs.inhand, source={"dataset_uid": dataset.uid, "episodes": held_ids}).to_info()
    model_path = model.save(request.out)
    config_path, log_path = sidecar_paths(request.out)
    _write_resolved_config(config_path, request, info)
    return TrainResult(model_path, config_path, log_path, config.training.epochs, seconds, history[-1].get("heldout", {}))


def _fit(config: ModelConfig, train: ModelInputs, held: ModelInputs | None, info: dict, request: TrainRequest):
    from tqdm import tqdm

    training = config.training
    torch.manual_seed(training.seed)
    generator = torch.Generator().manual_seed(training.seed)
    net = IhvsNet(config)
    optimizer = torch.optim.Adam(net.parameters(), lr=training.learning_rate)
    data = _Tensors(train, config)
    held_data = _Tensors(held, config) if held is not None else None
    n_transitions = data.episodes * data.steps
    batch = min(training.batch_size, n_transitions)
    steps_per_epoch = max(1, n_transitions // batch)
    _, log_path = sidecar_paths(request.out)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    history = []
    started = time.perf_counter()
    bar = tqdm(range(training.epochs), desc="train ihvs", unit="epoch", disable=not request.progress)
    with log_path.open("w") as log_file:
        for epoch in bar:
            net.train()
            order = torch.randperm(n_transitions, generator=generator)
            sums = dict.fromkeys(("loss", *TERMS), 0.0)
            for step in range(steps_per_epoch):
                progress = epoch + step / steps_per_epoch
                weight = kl_weight(config, progress)
                for group in optimizer.param_groups:
                    group["lr"] = learning_rate(config, progress)
                goals = torch.randint(data.episodes, (training.goal_batch_size,), generator=generator)
                loss, terms = ihvs_loss(net, data.batch(order[step * batch : (step + 1) * batch], goals), weight, generator)
                if not torch.isfinite(loss):
                    raise DataError(
                        f"training diverged at epoch {epoch + 1} (loss {float(loss)}): check the data (ihvs latent-map) "
                        "or raise std_floor_mm / sigma_x_mm in the model config"
                    )
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                for key, value in _as_floats(terms, loss).items():
                    sums[key] += value / steps_per_epoch
            if training.recentre_goals:
                net.eval()
                with torch.no_grad():
                    net.shift_origin(net.encode_hand(data.hand[:, 0])[0].mean(0))
            entry = {
                "epoch": epoch + 1, "kl_weight": weight, "learning_rate": optimizer.param_groups[0]["lr"], "train": sums,
                "elapsed_s": time.perf_counter() - started,
            }
            if held_data is not None:
                entry["heldout"] = _heldout(net, held_data, held, info, training.seed)
            history.append(entry)
            log_file.write(json.dumps(entry) + "\n")
            log_file.flush()
            postfix = {"loss": f"{sums['loss']:.4g}", "kl_x": f"{sums['kl_x']:.3g}", "kl_goal": f"{sums['kl_goal']:.3g}"}
            if "heldout" in entry:
                postfix["held"] = f"{entry['heldout']['loss']:.4g}"
                postfix["R2"] = "/".join(f"{entry['heldout']['latent_fit'][a]['r2']:.3f}" for a in ("x", "y"))
            bar.set_postfix(postfix)
    net.eval()
    return net, history, time.perf_counter() - started


def _heldout(net: IhvsNet, data: "_Tensors", inputs: ModelInputs, info: dict, seed: int) -> dict:
    """Held-out loss (same noise every epoch, so epochs compare) and the latent fit."""
    net.eval()
    with torch.no_grad():
        loss, terms = ihvs_loss(net, data.everything(), 1.0, torch.Generator().manual_seed(seed + 1))
        report = evaluate(IhvsModel(net, info), inputs)
    net.train()
    return {
        **_as_floats(terms, loss),
        "latent_fit": {a: {k: report["latent_fit"][a][k] for k in ("r2", "scale")} for a in ("x", "y")},
        "goal_error_mm": report["goal_error_mm"]["mean"],
    }


def _write_resolved_config(path: Path, request: TrainRequest, info: dict) -> None:
    from ruamel.yaml import YAML

    document = {
        "method": info["method"],
        "data": str(Path(request.data).resolve()),
        "model_file": str(Path(request.out).resolve()),
        "product": info["product_name"],
        "cameras": info["cameras"],
        "crops": info["crops"],
        "split": {k: info["dataset"][k] for k in ("uid", "train_episodes", "heldout_episodes")},
        "model": info["model_config"],
        "training_seconds": round(info["training"]["seconds"], 2),
    }
    yaml = YAML(typ="safe", pure=True)
    yaml.default_flow_style = None
    with path.open("w") as f:
        yaml.dump(json.loads(json.dumps(document)), f)

