"""The out-of-distribution guard: before ihvs servos with a product, and before it lowers one, it
asks whether the images look like those the model was trained on, and refuses if they do not.

    guard = Guard(model, model.guard_calibration)
    guard.check_inhand(inhand64).require("servo with this product")   # wrong product, bad grip
    guard.check_hand(hand64).require("lower the product")             # a scene never seen

What it looks at (``IhvsModel.inhand_signals`` and ``hand_signals``):

- ``inhand_recon``: how badly p(I_z | z) reconstructs the in-hand image. A product the in-hand
  decoder never saw (another print), or one hanging differently (turned on the pads), comes out
  blurred into the trained ones: the error rises several-fold.
- ``goal_std_mm``, ``z_std``: the spreads of p(x_g | z) and q(z | I_z).
- ``hand_recon``: how badly p(I | x) reconstructs the hand image: high for a view outside the
  trained region (the box moved, something in the way).
- ``x_std_mm``: the spread of q(x | I).

Calibration (``calibrate``): on the held-out episodes of the training data, frames the network
never trained on, each signal's limit is a margin times its ``quantile``: ``margin`` (1.5) for the
hand signals, from 21 frames per episode; ``inhand_margin`` (2.0) for the in-hand ones, from one
image per held-out episode, so their quantile rests on a handful of grips and a normal grip near
the end of the suction range (rarer among them) reconstructs up to 1.7 times worse, against 2.6
times and more for another print or a product turned by 5 degrees. It is stored in the
model file under ``guard`` (``ihvs train`` does it; ``ihvs calibrate guard`` adds it to an older
file). The same frames give the trust region of the estimates (the largest |x| and |x_g| per
axis, times TRUST_SCALE plus TRUST_MARGIN_MM), which the control loop enforces.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ihvs.control import TrustRegion
from ihvs.errors import CheckpointError, GuardError

VERSION = 1
INHAND_SIGNALS = ("inhand_recon", "goal_std_mm", "z_std")
HAND_SIGNALS = ("hand_recon", "x_std_mm")
DESCRIPTIONS = {
    "inhand_recon": "the in-hand image's reconstruction error",
    "goal_std_mm": "the goal's std (mm)",
    "z_std": "the std of z",
    "hand_recon": "the hand image's reconstruction error",
    "x_std_mm": "the position's std (mm)",
}
ADVICE = {
    "inhand": "is it the right product, and does it hang straight on the pads?",
    "hand": "the view below is not one the model was trained on: has the box moved, or is something in the way?",
}
DEFAULT_QUANTILE = 0.99
DEFAULT_MARGIN = 1.5
DEFAULT_INHAND_MARGIN = 2.0
TRUST_SCALE = 1.5
TRUST_MARGIN_MM = 3.0


@dataclass(frozen=True)
class GuardCalibration:
    """The guard's limits and the estimates' trust region, and what they were computed from."""

    limits: dict[str, float]
    quantile: float
    margin: float  # hand signals
    inhand_margin: float
    samples: dict[str, int]  # hand frames and in-hand images used
    position_range_mm: tuple[float, float]  # largest |x| per axis in the calibration frames
    goal_range_mm: tuple[float, float]  # largest |x_g| per axis
    source: dict = field(default_factory=dict)  # dataset uid and episodes
    version: int = VERSION

    def to_info(self) -> dict:
        return json_safe(asdict(self))

    @classmethod
    def from_info(cls, info, source: str = "model") -> "GuardCalibration":
        """Parse the ``guard`` metadata of a model file; ``CheckpointError`` if it is damaged."""
        try:
            if info.get("version") != VERSION:
                raise ValueError(f"guard calibration version {info.get('version')}, this ihvs reads {VERSION}")
            calibration = cls(
                limits={name: float(info["limits"][name]) for name in INHAND_SIGNALS + HAND_SIGNALS},
                quantile=float(info["quantile"]), margin=float(info["margin"]), inhand_margin=float(info["inhand_margin"]),
                samples={k: int(v) for k, v in info["samples"].items()},
                position_range_mm=tuple(float(v) for v in info["position_range_mm"]),
                goal_range_mm=tuple(float(v) for v in info["goal_range_mm"]),
                source=dict(info.get("source", {})),
            )
            numbers = [*calibration.limits.values(), *calibration.position_range_mm, *calibration.goal_range_mm]
            if len(calibration.position_range_mm) != 2 or len(calibration.goal_range_mm) != 2:
                raise ValueError("the ranges need two axes")
            if not all(math.isfinite(v) and v > 0 for v in numbers) or not 0 < calibration.quantile <= 1 or min(calibration.margin, calibration.inhand_margin) < 1:
                raise ValueError("limits and ranges must be positive numbers, the quantile in (0, 1], the margins at least 1")
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"{source}: the OOD guard calibration in the model file is damaged ({exc}): run 'ihvs calibrate guard'") from None
        return calibration

    @property
    def trust_region(self) -> TrustRegion:
        def widen(values):
            return (np.asarray(values, dtype=float) * TRUST_SCALE + TRUST_MARGIN_MM) / 1000.0

        return TrustRegion(position_m=widen(self.position_range_mm), goal_m=widen(self.goal_range_mm))


def json_safe(value):
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (np.generic,)):
        return value.item()
    return value


def calibrate(model, hand64: np.ndarray, inhand64: np.ndarray, quantile: float = DEFAULT_QUANTILE,
              margin: float = DEFAULT_MARGIN, source: dict | None = None,
              inhand_margin: float = DEFAULT_INHAND_MARGIN) -> GuardCalibration:
    """Limits from held-out frames: ``hand64`` (N x 64 x 64 x 3) and ``inhand64`` (M x ...)."""
    if len(hand64) == 0 or len(inhand64) == 0:
        raise ValueError("the guard needs held-out hand and in-hand frames to calibrate on")
    hand, inhand = model.hand_signals(hand64), model.inhand_signals(inhand64)
    values = {**{k: inhand[k] for k in INHAND_SIGNALS}, **{k: hand[k] for k in HAND_SIGNALS}}
    limits = {name: float((inhand_margin if name in INHAND_SIGNALS else margin) * np.quantile(v, quantile)) for name, v in values.items()}
    return GuardCalibration(
        limits=limits, quantile=float(quantile), margin=float(margin), inhand_margin=float(inhand_margin),
        samples={"hand": int(len(hand64)), "inhand": int(len(inhand64))},
        position_range_mm=tuple(float(v) for v in np.abs(hand["x_mm"]).max(axis=0)),
        goal_range_mm=tuple(float(v) for v in np.abs(inhand["goal_mm"]).max(axis=0)),
        source=json_safe(source or {}),
    )


@dataclass(frozen=True)
class Verdict:
    """The guard's look at one image: every signal, and those above their limits."""

    view: str  # "inhand" or "hand"
    signals: dict[str, float]
    limits: dict[str, float]

    @property
    def exceeded(self) -> list[str]:
        return [name for name, value in self.signals.items() if not value <= self.limits[name]]

    @property
    def ok(self) -> bool:
        return not self.exceeded

    def require(self, action: str) -> "Verdict":
        """Raise ``GuardError`` (saying which signals and by how much) unless the view is familiar."""
        if self.ok:
            return self
        reasons = "; ".join(
            f"{DESCRIPTIONS[name]} {self.signals[name]:.4g} is above its limit {self.limits[name]:.4g}"
            + (f" (x{self.signals[name] / self.limits[name]:.1f})" if math.isfinite(self.signals[name]) else "")
            for name in self.exceeded
        )
        raise GuardError(
            f"the out-of-distribution guard refuses to {action}: {reasons}: {ADVICE[self.view]} "
            "The arm is stopped and the product is still held.",
            view=self.view, signals=dict(self.signals), exceeded=self.exceeded,
        )


class Guard:
    """Checks images against a model's calibration (see the module docstring)."""

    def __init__(self, model, calibration: GuardCalibration):
        self.model, self.calibration = model, calibration

    def check_inhand(self, inhand64: np.ndarray) -> Verdict:
        signals = self.model.inhand_signals(np.asarray(inhand64)[None])
        return self._verdict("inhand", {name: float(signals[name][0]) for name in INHAND_SIGNALS})

    def check_hand(self, hand64: np.ndarray) -> Verdict:
        signals = self.model.hand_signals(np.asarray(hand64)[None])
        return self._verdict("hand", {name: float(signals[name][0]) for name in HAND_SIGNALS})

    def _verdict(self, view: str, signals: dict[str, float]) -> Verdict:
        return Verdict(view, signals, {name: self.calibration.limits[name] for name in signals})


def calibrate_model_file(path, data, quantile: float = DEFAULT_QUANTILE, margin: float = DEFAULT_MARGIN,
                         inhand_margin: float = DEFAULT_INHAND_MARGIN):
    """Calibrate the guard of the ihVS-NVAE model in ``path`` on the held-out episodes of its
    training data in ``data`` and store it in the file (the weights stay as they are)."""
    from ihvs.dataset import Dataset
    from ihvs.errors import DataError
    from ihvs.model import IhvsModel
    from ihvs.model_data import load_inputs

    model = IhvsModel.load(path, threads=None, check_guard=False)  # the calibration is replaced
    dataset = Dataset(data)
    split = model.info.get("dataset", {})
    if split.get("uid") != dataset.uid:
        raise DataError(f"{dataset.root} is not the data {path} was trained on (uid {dataset.uid}, the model's {split.get('uid')})")
    held = [i for i in split.get("heldout_episodes", []) if i in dataset.indices]
    if not held:
        raise DataError(f"{path} was trained without held-out episodes in {dataset.root}: the guard needs frames the model never saw")
    inputs = load_inputs(dataset, model.crops, held)
    calibration = calibrate(model, inputs.hand.reshape(-1, *inputs.hand.shape[2:]), inputs.inhand, quantile, margin,
                            {"dataset_uid": dataset.uid, "episodes": held}, inhand_margin)
    model.info["guard"] = calibration.to_info()
    model.save(path)
    return calibration
