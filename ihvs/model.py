"""A trained ihVS-NVAE for the control loop: one frame in, a position in metres out.

    model = IhvsModel.load("models/led.safetensors")
    model.check_compatible(cell_config, product_config)          # crops, cameras, product
    goal_m, goal_std_m = model.goal_from_inhand(model.inhand_input(inhand_frame.image))
    x_m, x_std_m = model.encode_hand(model.hand_input(hand_frame.image))
    u = gain * (goal_m - x_m)

Positions are the latent means in metres, in the robot's X and Y axes and scale, with the goal
distribution centred at the origin, so ``goal_m - x_m`` is the displacement still to go. Every
call runs under ``torch.inference_mode``; ``load`` sets torch to one thread by default, the
cheapest setting for one 64 x 64 frame at a time.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from ihvs.checkpoint import check_compatible, read_checkpoint, save_checkpoint
from ihvs.config import CAMERA_ROLES, CellConfig, ProductConfig
from ihvs.crop import MODEL_INPUT, Crop
from ihvs.errors import CheckpointError
from ihvs.model_config import ModelConfig
from ihvs.networks import IhvsNet, to_input

MM_PER_M = 1000.0


def _one(image64: np.ndarray) -> torch.Tensor:
    image = np.asarray(image64)
    if image.shape != (MODEL_INPUT, MODEL_INPUT, 3) or image.dtype != np.uint8:
        raise ValueError(f"expected one {MODEL_INPUT} x {MODEL_INPUT} x 3 uint8 image (crop it first), got {image.shape} {image.dtype}")
    return to_input(image[None])


class IhvsModel:
    """A trained network plus what it was trained with (``info``: the checkpoint metadata)."""

    method = "ihvs"

    def __init__(self, net: IhvsNet, info: dict[str, Any]):
        self.net = net.eval()
        self.info = info
        self.crops = {role: Crop.from_list(info["crops"][role]) for role in CAMERA_ROLES}

    @property
    def config(self) -> ModelConfig:
        return self.net.config

    @property
    def product_name(self) -> str:
        return str(self.info["product_name"])

    # --- files ---------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path, threads: int | None = 1, check_guard: bool = True) -> "IhvsModel":
        """Load a checkpoint; ``CheckpointError`` if the file is unusable. ``threads``: torch's
        intra-op threads for this process (None leaves the setting alone). ``check_guard``
        False lets a file with an old or damaged guard calibration load, to calibrate it anew."""
        tensors, info = read_checkpoint(path)
        if info.get("method") != cls.method:
            raise CheckpointError(f"{path}: a {info.get('method')!r} model, not an ihVS-NVAE one")
        try:
            config = ModelConfig.model_validate(info["model_config"])
            net = IhvsNet(config)
            net.load_state_dict(tensors, strict=True)
            for role in CAMERA_ROLES:
                Crop.from_list(info["crops"][role])
        except Exception as exc:  # noqa: BLE001  (any mismatch means the file does not describe this model)
            raise CheckpointError(f"{path}: the weights or metadata do not fit the ihVS-NVAE network ({exc})") from None
        if "guard" in info and check_guard:
            from ihvs.guard import GuardCalibration

            GuardCalibration.from_info(info["guard"], source=str(path))  # a damaged calibration is refused here
        if threads is not None:
            torch.set_num_threads(threads)
        return cls(net, info)

    def save(self, path: str | Path) -> Path:
        return save_checkpoint(path, self.net.state_dict(), self.info)

    @property
    def guard_calibration(self):
        """The OOD guard's thresholds stored with the model (``ihvs.guard``), or None."""
        if "guard" not in self.info:
            return None
        from ihvs.guard import GuardCalibration

        return GuardCalibration.from_info(self.info["guard"], source=f"model for {self.product_name}")

    def check_compatible(self, cell: CellConfig, product: ProductConfig) -> None:
        """Raise ``CheckpointError`` if the cameras, colour modes, crops or product differ from
        what the model was trained with."""
        check_compatible(self.info, cell, product, source=f"model for {self.product_name}")

    # --- inputs --------------------------------------------------------------------------
    def hand_input(self, image: np.ndarray) -> np.ndarray:
        """The 64 x 64 model input from a full hand-camera image, with the trained crop."""
        return self.crops["hand"].apply(image)

    def inhand_input(self, image: np.ndarray) -> np.ndarray:
        """The 64 x 64 model input from a full in-hand-camera image, with the trained crop."""
        return self.crops["inhand"].apply(image)

    # --- inference: one frame ------------------------------------------------------------
    def encode_hand(self, image64: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """q(x | I): latent position (mean, std), metres, shape (2,) each."""
        with torch.inference_mode():
            mean, std = self.net.encode_hand(_one(image64))
        return mean[0].numpy() / MM_PER_M, std[0].numpy() / MM_PER_M

    def goal_from_inhand(self, image64: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """p(x_g | z) at the mean of q(z | I_z): goal position (mean, std), metres."""
        with torch.inference_mode():
            z, _ = self.net.encode_inhand(_one(image64))
            mean, std = self.net.predict_goal(z)
        return mean[0].numpy() / MM_PER_M, std[0].numpy() / MM_PER_M

    def hand_reconstruction_error(self, image64: np.ndarray) -> float:
        """Mean squared pixel error (pixels in 0..1) of p(I | x) decoded at the mean of q(x | I).
        High for a scene the model never saw."""
        return float(self.hand_signals(np.asarray(image64)[None])["hand_recon"][0])

    def inhand_reconstruction_error(self, image64: np.ndarray) -> float:
        """Mean squared pixel error of p(I_z | z) decoded at the mean of q(z | I_z). High for an
        unfamiliar product or grip."""
        return float(self.inhand_signals(np.asarray(image64)[None])["inhand_recon"][0])

    # --- inference: many frames (evaluation) ----------------------------------------------
    def encode_hand_batch(self, images64: np.ndarray, chunk: int = 256) -> tuple[np.ndarray, np.ndarray]:
        """``N x 64 x 64 x 3`` uint8 to latent means and stds, ``N x 2`` each, metres."""
        means, stds = [], []
        with torch.inference_mode():
            for start in range(0, len(images64), chunk):
                mean, std = self.net.encode_hand(to_input(images64[start : start + chunk]))
                means.append(mean.numpy())
                stds.append(std.numpy())
        return np.concatenate(means) / MM_PER_M, np.concatenate(stds) / MM_PER_M

    def hand_signals(self, images64: np.ndarray, chunk: int = 256) -> dict[str, np.ndarray]:
        """What the OOD guard looks at in ``N x 64 x 64 x 3`` hand images: ``x_mm`` (N x 2, the mean
        of q(x | I)), ``x_std_mm`` (its largest std) and ``hand_recon`` (as
        ``hand_reconstruction_error``), per image."""
        parts: dict[str, list] = {"x_mm": [], "x_std_mm": [], "hand_recon": []}
        with torch.inference_mode():
            for start in range(0, len(images64), chunk):
                images = to_input(np.asarray(images64[start : start + chunk]))
                mean, std = self.net.encode_hand(images)
                parts["x_mm"].append(mean.numpy())
                parts["x_std_mm"].append(std.max(dim=1).values.numpy())
                parts["hand_recon"].append(((self.net.decode_hand(mean) - images) ** 2).mean(dim=(1, 2, 3)).numpy())
        return {k: np.concatenate(v).astype(float) for k, v in parts.items()}

    def inhand_signals(self, images64: np.ndarray, chunk: int = 256) -> dict[str, np.ndarray]:
        """What the OOD guard looks at in ``N x 64 x 64 x 3`` in-hand images: ``goal_mm`` (N x 2),
        ``goal_std_mm`` (the largest std of p(x_g | z)), ``z_std`` (the largest std of q(z | I_z))
        and ``inhand_recon`` (as ``inhand_reconstruction_error``), per image."""
        parts: dict[str, list] = {"goal_mm": [], "goal_std_mm": [], "z_std": [], "inhand_recon": []}
        with torch.inference_mode():
            for start in range(0, len(images64), chunk):
                images = to_input(np.asarray(images64[start : start + chunk]))
                z, z_std = self.net.encode_inhand(images)
                goal, goal_std = self.net.predict_goal(z)
                parts["goal_mm"].append(goal.numpy())
                parts["goal_std_mm"].append(goal_std.max(dim=1).values.numpy())
                parts["z_std"].append(z_std.max(dim=1).values.numpy())
                parts["inhand_recon"].append(((self.net.decode_inhand(z) - images) ** 2).mean(dim=(1, 2, 3)).numpy())
        return {k: np.concatenate(v).astype(float) for k, v in parts.items()}

    def goal_from_inhand_batch(self, images64: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``N x 64 x 64 x 3`` uint8 in-hand images to goal means and stds, ``N x 2``, metres."""
        with torch.inference_mode():
            z, _ = self.net.encode_inhand(to_input(images64))
            mean, std = self.net.predict_goal(z)
        return mean.numpy() / MM_PER_M, std.numpy() / MM_PER_M
