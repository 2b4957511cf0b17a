"""How well the latent follows the robot: the paper's Fig. 2 and the numbers behind it.

On held-out episodes, for every walk frame ``I_t`` (t >= 1):

- latent displacement ``x_t - x_g``, with ``x_g`` the mean of q(x | I_g) (the goal image);
- true displacement ``p_t - p_g``: the TCP position at the frame minus the goal pose, from the
  robot's own kinematics (evaluation only; the model never sees it).

Per axis, a least-squares line ``latent = scale * true + offset`` gives the scale and R^2. The goal
prediction error is ``|(x_g_pred - x_g) / scale|`` in mm per episode, ``x_g_pred`` the mean of
p(x_g | z) at the mean of q(z | I_z): the TCP offset at which a perfect servo to ``x_g_pred``
would stop. ``control_error_mm`` is what a controller acts on, frame by frame:
``|(x_g_pred - x_t) / scale - (p_g - p_t)|``. ``goal_latent_mm`` says where the goals sit in the
latent (the goal prior puts them around the origin).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ihvs.model_data import ModelInputs

AXES = ("x", "y")


def axis_fit(true: np.ndarray, latent: np.ndarray) -> dict[str, float]:
    """Least-squares ``latent = scale * true + offset`` and its R^2 (1-D arrays, same units)."""
    true, latent = np.asarray(true, float), np.asarray(latent, float)
    centred = true - true.mean()
    spread = float((centred**2).sum())
    if spread == 0.0:
        return {"r2": float("nan"), "scale": float("nan"), "offset_mm": float("nan")}
    scale = float((centred * (latent - latent.mean())).sum() / spread)
    offset = float(latent.mean() - scale * true.mean())
    residual = latent - (scale * true + offset)
    total = float(((latent - latent.mean()) ** 2).sum())
    r2 = 1.0 - float((residual**2).sum()) / total if total > 0 else float("nan")
    return {"r2": r2, "scale": scale, "offset_mm": offset * 1000.0}


def evaluate(model, inputs: ModelInputs) -> dict:
    """R^2 and scale per axis, goal-prediction error and control error, on ``inputs``.

    Returns the JSON-ready report plus (under ``"_arrays"``) the points the latent map draws.
    """
    e, frames = inputs.hand.shape[:2]
    means, stds = model.encode_hand_batch(inputs.hand.reshape(-1, *inputs.hand.shape[2:]))
    latent = means.reshape(e, frames, 2)
    predicted, _ = model.goal_from_inhand_batch(inputs.inhand)
    goal_latent = latent[:, 0]
    d_latent = (latent[:, 1:] - goal_latent[:, None]).reshape(-1, 2)
    d_true = (inputs.tcp_xy_m[:, 1:] - inputs.goal_xy_m[:, None]).reshape(-1, 2)

    fits = {axis: axis_fit(d_true[:, k], d_latent[:, k]) for k, axis in enumerate(AXES)}
    scale = np.array([fits[a]["scale"] for a in AXES])
    usable = np.where(np.isfinite(scale) & (np.abs(scale) > 1e-6), scale, 1.0)
    goal_err = np.linalg.norm((predicted - goal_latent) / usable, axis=1) * 1000.0
    to_go_latent = (predicted[:, None] - latent[:, 1:]) / usable
    to_go_true = inputs.goal_xy_m[:, None] - inputs.tcp_xy_m[:, 1:]
    control_err = np.linalg.norm(to_go_latent - to_go_true, axis=2).reshape(-1) * 1000.0

    report = {
        "episodes": [int(i) for i in inputs.episodes],
        "frames": int(d_true.shape[0]),
        "latent_fit": fits,
        "goal_error_mm": _stats(goal_err),
        "control_error_mm": _stats(control_err),
        "goal_latent_mm": {"mean": (goal_latent.mean(axis=0) * 1000.0).tolist(), "std": (goal_latent.std(axis=0) * 1000.0).tolist()},
        "latent_std_mm": {"median": float(np.median(stds) * 1000.0), "max": float(stds.max() * 1000.0)},
        "walk_extent_mm": {axis: float(np.abs(d_true[:, k]).max() * 1000.0) for k, axis in enumerate(AXES)},
    }
    report["_arrays"] = {
        "latent_mm": latent[:, 1:].reshape(-1, 2) * 1000.0,
        "true_displacement_mm": d_true * 1000.0,
        "goal_latent_mm": goal_latent * 1000.0,
        "goal_predicted_mm": predicted * 1000.0,
    }
    return report


def _stats(values: np.ndarray) -> dict:
    return {"mean": float(np.mean(values)), "std": float(np.std(values)), "n": int(values.size)}


def plot_latent_map(report: dict, out: Path, title: str = "") -> Path:
    """The paper's Fig. 2: latent means of held-out hand images, coloured by the true
    displacement from the goal (X as hue, Y as saturation), predicted goals as stars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import hsv_to_rgb

    arrays = report["_arrays"]
    latent, true = arrays["latent_mm"], arrays["true_displacement_mm"]
    span = np.maximum(np.abs(true).max(axis=0), 1e-9)
    hue = 0.33 * (true[:, 0] / span[0] + 1.0) / 2.0  # red (-X) to green (+X), as in the paper
    saturation = 0.15 + 0.85 * (true[:, 1] / span[1] + 1.0) / 2.0  # pale (-Y) to vivid (+Y)
    colours = hsv_to_rgb(np.stack([hue, saturation, np.full_like(hue, 0.9)], axis=1))

    fig, ax = plt.subplots(figsize=(6.4, 5.6), dpi=120)
    ax.scatter(latent[:, 0], latent[:, 1], c=colours, s=14, edgecolors="none", label="x_t (held-out frames)")
    ax.scatter(*arrays["goal_latent_mm"].T, marker="o", s=22, facecolors="none", edgecolors="k", linewidths=0.8, label="x_g from I_g")
    ax.scatter(*arrays["goal_predicted_mm"].T, marker="*", s=110, c="tab:blue", edgecolors="k", linewidths=0.4, label="x_g predicted from I_z")
    fit = report["latent_fit"]
    ax.set_xlabel(f"latent x [mm]   (R^2 {fit['x']['r2']:.3f}, scale {fit['x']['scale']:.3f})")
    ax.set_ylabel(f"latent y [mm]   (R^2 {fit['y']['r2']:.3f}, scale {fit['y']['scale']:.3f})")
    goal = report["goal_error_mm"]
    summary = f"goal error {goal['mean']:.2f} +- {goal['std']:.2f} mm (n={goal['n']})"
    ax.set_title(f"{title}\n{summary}" if title else summary, fontsize=10)
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def write_report(report: dict, path: Path, extra: dict | None = None) -> Path:
    """The JSON without the plotting arrays, with ``extra`` (model, data, ...) merged in."""
    data = {**(extra or {}), **{k: v for k, v in report.items() if not k.startswith("_")}}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")
    return path


def latent_map(model_path: Path, data: Path, out_png: Path, json_path: Path | None = None) -> dict:
    """Evaluate a model on a dataset's held-out episodes; write the figure (and the JSON)."""
    from ihvs.config import CAMERA_ROLES
    from ihvs.dataset import Dataset
    from ihvs.errors import DataError
    from ihvs.model import IhvsModel
    from ihvs.model_data import load_inputs

    model = IhvsModel.load(model_path, threads=None)
    dataset = Dataset(data)
    for role in CAMERA_ROLES:
        trained, here = model.info["cameras"][role], dataset.camera(role)
        if trained != here:
            raise DataError(f"{dataset.root}: {role} images from camera {here}, but the model was trained on {trained}")
    if dataset.product().name != model.product_name:
        raise DataError(f"{dataset.root} holds {dataset.product().name!r} data; the model is for {model.product_name!r}")
    split = model.info["dataset"]
    if split["uid"] == dataset.uid and split["heldout_episodes"]:
        episodes, used = [i for i in split["heldout_episodes"] if i in dataset.indices], "heldout"
    else:
        episodes, used = list(dataset.indices), "all (the model was not trained on this dataset)"
    if not episodes:
        raise DataError(f"{dataset.root}: none of the model's held-out episodes are in this dataset")
    report = evaluate(model, load_inputs(dataset, model.crops, episodes))
    report["episodes_used"] = used
    plot_latent_map(report, out_png, title=f"{model.product_name}: {len(episodes)} {used.split(' ')[0]} episodes")
    if json_path is not None:
        write_report(report, json_path, {"model": str(model_path), "data": str(data), "product": model.product_name})
    return report
