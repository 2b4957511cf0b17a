"""Trained models as the control loop's ``Estimator``, chosen by the method a model file records.

    estimator = load_estimator("models/led.safetensors", cell_config, product)
    estimator.method        # "ihvs" or "cfil"

The file is checked against the cell and product before use (cameras, colour modes, crops,
product geometry); a mismatch is a ``CheckpointError`` naming what changed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ihvs.config import CellConfig, ProductConfig
from ihvs.control import Goal
from ihvs.errors import CheckpointError


class IhvsEstimator:
    """ihVS-NVAE: ``x_t`` from q(x | I_t), the goal from p(x_g | z) at the mean of q(z | I_z).
    The goal already holds how the product hangs, so there is no final correction. With a guard
    calibration in the model file it carries the OOD ``guard`` and the estimates' ``trust_region``."""

    method = "ihvs"

    def __init__(self, model):
        self.model = model
        calibration = model.guard_calibration
        self.guard = None
        self.trust_region = None
        if calibration is not None:
            from ihvs.guard import Guard

            self.guard = Guard(model, calibration)
            self.trust_region = calibration.trust_region

    def hand_position(self, image64: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.model.encode_hand(image64)

    def goal(self, inhand64: np.ndarray) -> Goal:
        mean, std = self.model.goal_from_inhand(inhand64)
        return Goal(mean, std)


def model_method(path: str | Path) -> str:
    """The method a model file was trained with (``CheckpointError`` if unreadable)."""
    from ihvs.checkpoint import read_checkpoint

    _, info = read_checkpoint(path)
    return str(info.get("method"))


def load_estimator(
    path: str | Path, cell: CellConfig, product: ProductConfig, method: str | None = None, threads: int | None = 1,
    cfil_approach: str | None = None,
):
    """The estimator in a model file, checked against ``cell`` and ``product``. With ``method``
    given, a file of another method is refused; ``cfil_approach`` overrides a CFIL model's."""
    found = model_method(path)
    if method is not None and found != method:
        raise CheckpointError(f"{path} holds a {found!r} model, but --method {method} was asked for: pass a model trained with --method {method}")
    if found == "ihvs":
        from ihvs.model import IhvsModel

        model = IhvsModel.load(path, threads=threads)
        model.check_compatible(cell, product)
        return IhvsEstimator(model)
    if found == "cfil":
        from ihvs.cfil import CfilModel

        model = CfilModel.load(path, threads=threads)
        model.check_compatible(cell, product)
        return model.estimator(cfil_approach)
    raise CheckpointError(f"{path}: a model of unknown method {found!r} (known: ihvs, cfil)")
