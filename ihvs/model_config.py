"""The ihVS-NVAE model config: every hyperparameter of the model and its training.

    config = load_model_config("configs/models/ihvs.yaml")

Validated like the cell and product configs (unknown keys refused, messages naming the file,
line and key). Lengths are millimetres: the model works in millimetres because latents of
0.01 m are badly conditioned; the inference API speaks metres. A checkpoint stores the
*resolved* config (``sigma_g_mm.y`` filled in from the product), so a model is always rebuilt
exactly as it was trained.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path

from typing import Literal

from pydantic import Field, model_validator

from ihvs.schema import StrictModel
from ihvs.yamlio import load_model

DEFAULT_MODEL_CONFIG = Path(str(resources.files("ihvs.configs") / "models" / "ihvs.yaml"))
X_DIM = 2  # the latent position is the robot's X and Y, by construction of the loss


class GoalSpread(StrictModel):
    """sigma_g per axis, mm. ``y: null`` means: derive it from the product's suction range."""

    x: float = Field(gt=0, le=100)
    y: float | None = Field(None, gt=0, le=100)


class NetworkConfig(StrictModel):
    encoder_channels: list[int] = Field([16, 32, 32, 32], min_length=1, max_length=5)
    decoder_channels: list[int] = Field([32, 32, 32, 16], min_length=1, max_length=5)
    hidden_units: int = Field(16, ge=2, le=1024)
    hidden_layers: int = Field(2, ge=1, le=8)
    leaky_slope: float = Field(0.01, ge=0, lt=1)
    decoder_hidden_units: int = Field(128, ge=2, le=4096)
    # The position heads output this many mm per unit: latents of tens of mm from unit-scale
    # activations, without waiting for Adam to grow the last layer's weights.
    head_scale_mm: float = Field(10.0, gt=0, le=1000)

    @model_validator(mode="after")
    def _sizes(self) -> "NetworkConfig":
        if any(c < 1 or c > 512 for c in self.encoder_channels + self.decoder_channels):
            raise ValueError("channel counts must be 1..512")
        if len(self.encoder_channels) != len(self.decoder_channels):
            raise ValueError("encoder_channels and decoder_channels need the same length (one per 2x scale)")
        return self


class TrainingConfig(StrictModel):
    learning_rate: float = Field(3e-4, gt=0, le=0.1)
    # The rate follows a half cosine from learning_rate down to learning_rate * this over the
    # epochs (1 keeps it constant). Small steps at the end stop the goal predictor jittering
    # between epochs, so the last epoch's model is as good as the best.
    final_lr_fraction: float = Field(0.1, gt=0, le=1)
    epochs: int = Field(100, ge=1, le=100_000)
    batch_size: int = Field(32, ge=2, le=4096)  # 1 trains badly (DESIGN.md pitfalls)
    goal_batch_size: int = Field(16, ge=1, le=4096)
    kl_warmup_epochs: int = Field(10, ge=0, le=10_000)
    kl_warmup_start: float = Field(0.1, gt=0, le=1)
    holdout_fraction: float = Field(0.17, ge=0, lt=1)
    # After every epoch, move the latent origin to the mean of q(x_g | I_g) over the training
    # goals. A shift of the origin leaves L_x and L_z unchanged and only lowers the two goal-prior
    # KL terms; by gradient steps alone (at most ~lr per step on an offset) it takes thousands
    # of steps, and until then p(x_g | z) is pulled between its prior and a far-away target.
    recentre_goals: bool = True
    threads: int = Field(1, ge=1, le=256)
    seed: int = 0


class ModelConfig(StrictModel):
    name: str = "ihvs"
    z_dim: int = Field(4, ge=1, le=64)
    dt_s: float = Field(0.5, gt=0, le=10)
    # Which u_t the transition prior N(x_t + dt u_t, sigma_x^2) uses: "step_mean", the mean over
    # the step of the commanded speedL profile (ramp at the sent acceleration, then hold), or
    # "sent", the commanded velocity itself (the paper's simplification).
    transition_velocity: Literal["step_mean", "sent"] = "step_mean"
    sigma_x_mm: float = Field(0.05, gt=0, le=50)
    sigma_g_mm: GoalSpread = GoalSpread(x=1.0)
    std_floor_mm: float = Field(0.01, gt=0, le=10)
    z_std_floor: float = Field(0.01, gt=0, le=10)
    image_std: float = Field(0.3, gt=0, le=1)
    network: NetworkConfig = NetworkConfig()
    training: TrainingConfig = TrainingConfig()

    @model_validator(mode="after")
    def _floors(self) -> "ModelConfig":
        if self.std_floor_mm >= self.sigma_x_mm:
            raise ValueError(
                f"std_floor_mm {self.std_floor_mm} must stay below sigma_x_mm {self.sigma_x_mm}: a posterior "
                "that cannot be as sharp as the transition noise fights the transition prior"
            )
        return self

    @property
    def x_dim(self) -> int:
        return X_DIM

    @property
    def is_resolved(self) -> bool:
        return self.sigma_g_mm.y is not None

    def resolved(self, suction_offset_range_mm: float) -> "ModelConfig":
        """This config with ``sigma_g_mm.y`` filled in from the product's suction range."""
        if self.is_resolved:
            return self
        # The offset is drawn uniformly from [-range, +range]: its std is range / sqrt(3).
        spread = max(suction_offset_range_mm / math.sqrt(3.0), self.sigma_g_mm.x)
        return self.model_copy(update={"sigma_g_mm": GoalSpread(x=self.sigma_g_mm.x, y=spread)})

    def with_training(self, **changes) -> "ModelConfig":
        """A copy with some training settings replaced (validated)."""
        training = TrainingConfig.model_validate({**self.training.model_dump(), **changes})
        return self.model_copy(update={"training": training})


def load_model_config(path: str | Path = DEFAULT_MODEL_CONFIG) -> ModelConfig:
    return load_model(Path(path), ModelConfig)
